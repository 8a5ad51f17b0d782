//! The Prometheus metrics every rayfarm process serves on `/metrics` (docs/architecture.md, "Observability"),
//! with the Prometheus project's own client. Workers count what they process and send;
//! the orchestrator also reports queue depths and workers per service and state.
//!
//! Every series lives in a [`Scope`]: a label set fixed for one job. A worker or a
//! `--processes` render has one job and an empty scope; the operator serves every
//! RenderJob's orchestrator on its one `/metrics` and scopes each by `renderjob`, so
//! two jobs at once never overwrite each other's gauges. Dropping a scope removes its
//! series, so a finished job's queue depths do not linger.

use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;
use std::collections::HashSet;
use std::net::SocketAddr;
use std::sync::atomic::AtomicU64;
use std::sync::{Arc, Mutex};

/// A label set: the scope's labels, then the series' own (`service`, `state`).
pub type Labels = Vec<(String, String)>;

/// Seconds counter (float).
pub type SecondsCounter = Counter<f64, AtomicU64>;

/// One process's metric families (names get the `rayfarm_` prefix; counters a `_total`
/// suffix). Count through a [`Scope`].
pub struct Metrics {
    registry: Registry,
    paths_completed: Family<Labels, Counter>,
    rays_traced: Family<Labels, Counter>,
    bytes_sent: Family<Labels, Counter>,
    bytes_received: Family<Labels, Counter>,
    bags_enqueued: Family<Labels, Counter>,
    bags_processed: Family<Labels, Counter>,
    busy_seconds: Family<Labels, SecondsCounter>,
    queue_bags: Family<Labels, Gauge>,
    workers: Family<Labels, Gauge>,
    paths_total: Family<Labels, Gauge>,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    /// A fresh set of metric families in their own registry.
    pub fn new() -> Metrics {
        let mut registry = Registry::with_prefix("rayfarm");
        let m = Metrics {
            paths_completed: Family::default(),
            rays_traced: Family::default(),
            bytes_sent: Family::default(),
            bytes_received: Family::default(),
            bags_enqueued: Family::default(),
            bags_processed: Family::default(),
            busy_seconds: Family::default(),
            queue_bags: Family::default(),
            workers: Family::default(),
            paths_total: Family::default(),
            registry: Registry::default(),
        };
        registry.register(
            "paths_completed",
            "Camera paths completed",
            m.paths_completed.clone(),
        );
        registry.register(
            "rays_traced",
            "Rays advanced through a treelet, by service",
            m.rays_traced.clone(),
        );
        registry.register(
            "bytes_sent",
            "Bag bytes written to ray-queue shards",
            m.bytes_sent.clone(),
        );
        registry.register(
            "bytes_received",
            "Bag bytes read from ray-queue shards",
            m.bytes_received.clone(),
        );
        registry.register(
            "bags_enqueued",
            "Bags written to shards (workers) or queued (orchestrator)",
            m.bags_enqueued.clone(),
        );
        registry.register(
            "bags_processed",
            "Bags processed (workers) or acknowledged (orchestrator)",
            m.bags_processed.clone(),
        );
        registry.register(
            "worker_busy_seconds",
            "Seconds spent processing bags",
            m.busy_seconds.clone(),
        );
        registry.register(
            "queue_bags",
            "Bags waiting in a service's queue",
            m.queue_bags.clone(),
        );
        registry.register("workers", "Workers by service and state", m.workers.clone());
        registry.register(
            "paths",
            "Paths of the current job phase",
            m.paths_total.clone(),
        );
        Metrics { registry, ..m }
    }

    /// A scope whose series carry `labels` (empty: the process's only job).
    pub fn scope(self: &Arc<Self>, labels: &[(&str, &str)]) -> Scope {
        let s = Scope {
            metrics: self.clone(),
            base: labels
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
            made: Mutex::new(HashSet::new()),
        };
        // The job's series without further labels exist from the start, at zero, so a
        // scrape before the first bag already sees them (and `rate` has a baseline).
        s.paths_completed();
        s.bytes_sent();
        s.bytes_received();
        s.bags_enqueued();
        s.bags_processed();
        s.busy_seconds();
        s
    }

    /// The Prometheus text exposition of every metric.
    pub fn render(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = encode(&mut out, &self.registry);
        out
    }
}

/// Which family a series belongs to (so a scope can remove what it created).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
enum Kind {
    PathsCompleted,
    RaysTraced,
    BytesSent,
    BytesReceived,
    BagsEnqueued,
    BagsProcessed,
    BusySeconds,
    QueueBags,
    Workers,
    PathsTotal,
}

/// The series of one job: handles into [`Metrics`] with the job's labels.
pub struct Scope {
    metrics: Arc<Metrics>,
    base: Labels,
    made: Mutex<HashSet<(Kind, Labels)>>,
}

impl Scope {
    fn labels(&self, kind: Kind, extra: &[(&str, &str)]) -> Labels {
        let mut l = self.base.clone();
        l.extend(extra.iter().map(|(k, v)| (k.to_string(), v.to_string())));
        if let Ok(mut made) = self.made.lock() {
            made.insert((kind, l.clone()));
        }
        l
    }

    fn counter(&self, kind: Kind, f: &Family<Labels, Counter>, extra: &[(&str, &str)]) -> Counter {
        f.get_or_create(&self.labels(kind, extra)).clone()
    }

    fn gauge(&self, kind: Kind, f: &Family<Labels, Gauge>, extra: &[(&str, &str)]) -> Gauge {
        f.get_or_create(&self.labels(kind, extra)).clone()
    }

    /// Camera paths that ended (at the worker that ended them / accepted by the
    /// orchestrator).
    pub fn paths_completed(&self) -> Counter {
        self.counter(Kind::PathsCompleted, &self.metrics.paths_completed, &[])
    }

    /// Rays advanced through a treelet, by service (`trace[t]`).
    pub fn rays_traced(&self, service: &str) -> Counter {
        let f = &self.metrics.rays_traced;
        self.counter(Kind::RaysTraced, f, &[("service", service)])
    }

    /// Bag bytes written to ray-queue shards.
    pub fn bytes_sent(&self) -> Counter {
        self.counter(Kind::BytesSent, &self.metrics.bytes_sent, &[])
    }

    /// Bag bytes read from ray-queue shards.
    pub fn bytes_received(&self) -> Counter {
        self.counter(Kind::BytesReceived, &self.metrics.bytes_received, &[])
    }

    /// Bags written to shards (workers) or entered into service queues (orchestrator).
    pub fn bags_enqueued(&self) -> Counter {
        self.counter(Kind::BagsEnqueued, &self.metrics.bags_enqueued, &[])
    }

    /// Bags processed (workers) or acknowledged (orchestrator).
    pub fn bags_processed(&self) -> Counter {
        self.counter(Kind::BagsProcessed, &self.metrics.bags_processed, &[])
    }

    /// Seconds spent processing bags.
    pub fn busy_seconds(&self) -> SecondsCounter {
        let l = self.labels(Kind::BusySeconds, &[]);
        self.metrics.busy_seconds.get_or_create(&l).clone()
    }

    /// Bags waiting in a service's queue (orchestrator).
    pub fn queue_bags(&self, service: &str) -> Gauge {
        let f = &self.metrics.queue_bags;
        self.gauge(Kind::QueueBags, f, &[("service", service)])
    }

    /// Workers hosting a service, by state `busy` or `idle` (orchestrator).
    pub fn workers(&self, service: &str, state: &str) -> Gauge {
        let f = &self.metrics.workers;
        self.gauge(Kind::Workers, f, &[("service", service), ("state", state)])
    }

    /// Paths the job will trace in the current phase (orchestrator).
    pub fn paths_total(&self) -> Gauge {
        self.gauge(Kind::PathsTotal, &self.metrics.paths_total, &[])
    }
}

impl Drop for Scope {
    fn drop(&mut self) {
        let made = std::mem::take(self.made.get_mut().unwrap_or_else(|e| e.into_inner()));
        let m = &self.metrics;
        for (kind, l) in made {
            match kind {
                Kind::PathsCompleted => m.paths_completed.remove(&l),
                Kind::RaysTraced => m.rays_traced.remove(&l),
                Kind::BytesSent => m.bytes_sent.remove(&l),
                Kind::BytesReceived => m.bytes_received.remove(&l),
                Kind::BagsEnqueued => m.bags_enqueued.remove(&l),
                Kind::BagsProcessed => m.bags_processed.remove(&l),
                Kind::BusySeconds => m.busy_seconds.remove(&l),
                Kind::QueueBags => m.queue_bags.remove(&l),
                Kind::Workers => m.workers.remove(&l),
                Kind::PathsTotal => m.paths_total.remove(&l),
            };
        }
    }
}

/// Serve `GET /metrics` on `addr` (port 0: any free port) until the process exits;
/// returns the bound address.
pub async fn serve(metrics: Arc<Metrics>, addr: SocketAddr) -> std::io::Result<SocketAddr> {
    let listener = tokio::net::TcpListener::bind(addr).await?;
    let bound = listener.local_addr()?;
    let app = axum::Router::new().route(
        "/metrics",
        axum::routing::get(move || {
            let m = metrics.clone();
            async move {
                (
                    [(
                        axum::http::header::CONTENT_TYPE,
                        "application/openmetrics-text; version=1.0.0; charset=utf-8",
                    )],
                    m.render(),
                )
            }
        }),
    );
    tokio::spawn(async move {
        let _ = axum::serve(listener, app).await;
    });
    Ok(bound)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_carry_the_prefix_and_labels() {
        let m = Arc::new(Metrics::new());
        let s = m.scope(&[]);
        s.paths_completed().inc_by(7);
        s.rays_traced("trace[2]").inc();
        s.queue_bags("shade").set(3);
        let t = m.render();
        assert!(t.contains("rayfarm_paths_completed_total 7"), "{t}");
        assert!(
            t.contains("rayfarm_rays_traced_total{service=\"trace[2]\"} 1"),
            "{t}"
        );
        assert!(t.contains("rayfarm_queue_bags{service=\"shade\"} 3"), "{t}");
    }

    #[test]
    fn jobs_in_one_registry_keep_their_own_series_and_drop_them_when_done() {
        let m = Arc::new(Metrics::new());
        let a = m.scope(&[("renderjob", "ns/a")]);
        let b = m.scope(&[("renderjob", "ns/b")]);
        a.queue_bags("shade").set(5);
        b.queue_bags("shade").set(9);
        a.paths_completed().inc_by(2);
        a.paths_completed().inc_by(3);
        b.workers("trace[0]", "busy").set(4);
        let t = m.render();
        assert!(
            t.contains("rayfarm_queue_bags{renderjob=\"ns/a\",service=\"shade\"} 5"),
            "{t}"
        );
        assert!(
            t.contains("rayfarm_queue_bags{renderjob=\"ns/b\",service=\"shade\"} 9"),
            "{t}"
        );
        assert!(
            t.contains("rayfarm_paths_completed_total{renderjob=\"ns/a\"} 5"),
            "{t}"
        );
        assert!(
            t.contains("rayfarm_workers{renderjob=\"ns/b\",service=\"trace[0]\",state=\"busy\"} 4"),
            "{t}"
        );
        drop(a);
        let t = m.render();
        assert!(!t.contains("ns/a"), "{t}");
        assert!(
            t.contains("rayfarm_queue_bags{renderjob=\"ns/b\",service=\"shade\"} 9"),
            "{t}"
        );
    }
}
