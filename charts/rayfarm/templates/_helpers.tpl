{{/*
Shared template helpers of the rayfarm chart.
*/}}

{{/*
The chart name, or nameOverride. Truncated to 63 characters: Kubernetes names and
label values are limited to that.
*/}}
{{- define "rayfarm.name" -}}
{{- default .Chart.Name .Values.nameOverride | trunc 63 | trimSuffix "-" }}
{{- end }}

{{/*
The fully qualified name used as the prefix of every object: fullnameOverride, else
"<release>-<name>", or the release name alone when it already contains the name.
*/}}
{{- define "rayfarm.fullname" -}}
{{- if .Values.fullnameOverride }}
{{- .Values.fullnameOverride | trunc 63 | trimSuffix "-" }}
{{- else }}
{{- $name := default .Chart.Name .Values.nameOverride }}
{{- if contains $name .Release.Name }}
{{- .Release.Name | trunc 63 | trimSuffix "-" }}
{{- else }}
{{- printf "%s-%s" .Release.Name $name | trunc 63 | trimSuffix "-" }}
{{- end }}
{{- end }}
{{- end }}

{{/*
"name-version" for the helm.sh/chart label.
*/}}
{{- define "rayfarm.chart" -}}
{{- printf "%s-%s" .Chart.Name .Chart.Version | replace "+" "_" | trunc 63 | trimSuffix "-" }}
{{- end }}

{{/*
Labels that select the operator's pods. Every workload of this chart is the operator,
so the component is part of the selector: worker pods (created by the operator, with
app.kubernetes.io/component=worker) never match it. Selectors are immutable: do not
change these on upgrade.
*/}}
{{- define "rayfarm.selectorLabels" -}}
app.kubernetes.io/name: {{ include "rayfarm.name" . }}
app.kubernetes.io/instance: {{ .Release.Name }}
app.kubernetes.io/component: operator
{{- end }}

{{/*
Common labels of every object of the chart.
*/}}
{{- define "rayfarm.labels" -}}
helm.sh/chart: {{ include "rayfarm.chart" . }}
{{ include "rayfarm.selectorLabels" . }}
app.kubernetes.io/part-of: rayfarm
{{- if .Chart.AppVersion }}
app.kubernetes.io/version: {{ .Chart.AppVersion | quote }}
{{- end }}
app.kubernetes.io/managed-by: {{ .Release.Service }}
{{- end }}

{{/*
The operator's ServiceAccount name.
*/}}
{{- define "rayfarm.serviceAccountName" -}}
{{- if .Values.serviceAccount.create }}
{{- default (include "rayfarm.fullname" .) .Values.serviceAccount.name }}
{{- else }}
{{- default "default" .Values.serviceAccount.name }}
{{- end }}
{{- end }}

{{/*
"repository:tag" of one of .Values.image's entries; an empty tag means the appVersion.
Usage: include "rayfarm.image" (list . .Values.image.worker)
*/}}
{{- define "rayfarm.image" -}}
{{- $root := index . 0 }}
{{- $image := index . 1 }}
{{- printf "%s:%s" $image.repository (default $root.Chart.AppVersion $image.tag) }}
{{- end }}
