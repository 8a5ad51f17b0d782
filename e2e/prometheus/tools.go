//go:build tools

// Package tools pins the Prometheus server the e2e run scrapes the cluster with:
// upstream's, built with only the Kubernetes service discovery (Debian's package has
// none). See build.sh.
package tools

import _ "github.com/prometheus/prometheus/cmd/prometheus"
