//! The Prometheus metrics every rayfarm process serves on `/metrics` (DESIGN.md §6),
//! with the Prometheus project's own client. Workers count what they process and send;
//! the orchestrator also reports queue depths and workers per service and state.

use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::AtomicU64;

/// Label set of per-service series.
pub type Labels = Vec<(String, String)>;

/// One process's metrics (names get the `rayfarm_` prefix; counters a `_total` suffix).
pub struct Metrics {
    registry: Registry,
    /// Camera paths that ended (at the worker that ended them / accepted by the
    /// orchestrator).
    pub paths_completed: Counter,
    /// Rays advanced through a treelet, by service (`trace[t]`).
    pub rays_traced: Family<Labels, Counter>,
    /// Bag bytes written to ray-queue shards.
    pub bytes_sent: Counter,
    /// Bag bytes read from ray-queue shards.
    pub bytes_received: Counter,
    /// Bags written to shards (workers) or entered into service queues (orchestrator).
    pub bags_enqueued: Counter,
    /// Bags processed (workers) or acknowledged (orchestrator).
    pub bags_processed: Counter,
    /// Seconds spent processing bags.
    pub busy_seconds: Counter<f64, AtomicU64>,
    /// Bags waiting in each service's queue (orchestrator).
    pub queue_bags: Family<Labels, Gauge>,
    /// Workers by service and state (orchestrator).
    pub workers: Family<Labels, Gauge>,
    /// Paths the job will trace in the current phase (orchestrator).
    pub paths_total: Gauge,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    /// A fresh set of metrics in its own registry.
    pub fn new() -> Metrics {
        let mut registry = Registry::with_prefix("rayfarm");
        let m = Metrics {
            paths_completed: Counter::default(),
            rays_traced: Family::default(),
            bytes_sent: Counter::default(),
            bytes_received: Counter::default(),
            bags_enqueued: Counter::default(),
            bags_processed: Counter::default(),
            busy_seconds: Counter::default(),
            queue_bags: Family::default(),
            workers: Family::default(),
            paths_total: Gauge::default(),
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

    /// The label set `{service="..."}`.
    pub fn service(s: &str) -> Labels {
        vec![("service".into(), s.into())]
    }

    /// The Prometheus text exposition of every metric.
    pub fn render(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = encode(&mut out, &self.registry);
        out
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
        let m = Metrics::new();
        m.paths_completed.inc_by(7);
        m.rays_traced
            .get_or_create(&Metrics::service("trace[2]"))
            .inc();
        m.queue_bags
            .get_or_create(&Metrics::service("shade"))
            .set(3);
        let t = m.render();
        assert!(t.contains("rayfarm_paths_completed_total 7"), "{t}");
        assert!(
            t.contains("rayfarm_rays_traced_total{service=\"trace[2]\"} 1"),
            "{t}"
        );
        assert!(t.contains("rayfarm_queue_bags{service=\"shade\"} 3"), "{t}");
    }
}
