//! Leader election over a `coordination.k8s.io` Lease, so that the operator can run as
//! several replicas: one (the holder) reconciles RenderJobs and serves their
//! orchestrators; the others wait and take over when its Lease expires
//! ([`LEASE_SECONDS`] after it stopped renewing) or at once when it steps down on
//! SIGTERM. The holder labels its pod [`LEADER_LABEL`]: the orchestrator Services select
//! it, so workers always reach the replica that serves their job. The job itself
//! survives the change of leader: the new one continues each render from its journal.
//!
//! Writes go through the API server's optimistic concurrency (a replace carries the
//! resourceVersion read), so two candidates never both believe they hold the Lease.

use k8s_openapi::api::coordination::v1::{Lease, LeaseSpec};
use k8s_openapi::api::core::v1::Pod;
use k8s_openapi::apimachinery::pkg::apis::meta::v1::MicroTime;
use k8s_openapi::jiff::Timestamp;
use kube::api::{ObjectMeta, Patch, PatchParams, PostParams};
use kube::{Api, Client};
use std::time::Duration;

/// How long a Lease is valid without renewal.
pub const LEASE_SECONDS: i32 = 15;
/// How often the holder renews, and candidates retry.
pub const RENEW_EVERY: Duration = Duration::from_secs(2);
/// The label of the leading operator pod (`"true"`).
pub const LEADER_LABEL: &str = "rayfarm.dev/leader";

/// Why the Lease could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum LeaseError {
    /// The API call failed.
    #[error("the leader Lease {name}: {source}")]
    Api {
        /// The Lease.
        name: String,
        /// Why.
        #[source]
        source: kube::Error,
    },
}

/// One candidate for the Lease.
pub struct Elector {
    leases: Api<Lease>,
    pods: Api<Pod>,
    name: String,
    /// This replica's identity: its pod name.
    pub holder: String,
}

impl Elector {
    /// A candidate `holder` (its pod's name) for Lease `name` in `namespace`.
    pub fn new(client: Client, namespace: &str, name: &str, holder: &str) -> Elector {
        Elector {
            leases: Api::namespaced(client.clone(), namespace),
            pods: Api::namespaced(client, namespace),
            name: name.to_string(),
            holder: holder.to_string(),
        }
    }

    fn err(&self, source: kube::Error) -> LeaseError {
        LeaseError::Api {
            name: self.name.clone(),
            source,
        }
    }

    /// Wait until this replica holds the Lease, then label its pod as the leader.
    pub async fn acquire(&self) -> Result<(), LeaseError> {
        let mut waiting_for = String::new();
        loop {
            match self.try_hold().await {
                Ok(None) => break,
                Ok(Some(other)) => {
                    if other != waiting_for {
                        tracing::info!(holder = %other, "another replica leads: waiting for its Lease");
                        waiting_for = other;
                    }
                }
                Err(e) => tracing::warn!(error = %e, "cannot read the leader Lease (retrying)"),
            }
            tokio::time::sleep(RENEW_EVERY).await;
        }
        tracing::info!(lease = %self.name, holder = %self.holder, "leading");
        self.label(true).await;
        Ok(())
    }

    /// Take or renew the Lease: `None` when this replica holds it now, else the holder.
    pub async fn try_hold(&self) -> Result<Option<String>, LeaseError> {
        let now = MicroTime(Timestamp::now());
        let Some(mut lease) = self
            .leases
            .get_opt(&self.name)
            .await
            .map_err(|e| self.err(e))?
        else {
            let lease = Lease {
                metadata: ObjectMeta {
                    name: Some(self.name.clone()),
                    ..Default::default()
                },
                spec: Some(LeaseSpec {
                    holder_identity: Some(self.holder.clone()),
                    lease_duration_seconds: Some(LEASE_SECONDS),
                    acquire_time: Some(now.clone()),
                    renew_time: Some(now),
                    lease_transitions: Some(0),
                    ..Default::default()
                }),
            };
            return match self.leases.create(&PostParams::default(), &lease).await {
                Ok(_) => Ok(None),
                // Another candidate created it first.
                Err(kube::Error::Api(e)) if e.code == 409 => Ok(Some(String::new())),
                Err(e) => Err(self.err(e)),
            };
        };
        let spec = lease.spec.get_or_insert_with(Default::default);
        let holder = spec.holder_identity.clone().unwrap_or_default();
        let expired = match (&spec.renew_time, spec.lease_duration_seconds) {
            (Some(t), Some(d)) => {
                let age = Timestamp::now().duration_since(t.0).as_secs_f64();
                age > f64::from(d)
            }
            _ => true,
        };
        let mine = holder == self.holder;
        if !mine && !holder.is_empty() && !expired {
            return Ok(Some(holder));
        }
        if !mine {
            spec.acquire_time = Some(now.clone());
            spec.lease_transitions = Some(spec.lease_transitions.unwrap_or(0) + 1);
        }
        spec.holder_identity = Some(self.holder.clone());
        spec.lease_duration_seconds = Some(LEASE_SECONDS);
        spec.renew_time = Some(now);
        match self
            .leases
            .replace(&self.name, &PostParams::default(), &lease)
            .await
        {
            Ok(_) => Ok(None),
            // Changed since it was read: another candidate took or renewed it.
            Err(kube::Error::Api(e)) if e.code == 409 => Ok(Some(holder)),
            Err(e) => Err(self.err(e)),
        }
    }

    /// Renew the Lease until it is lost; returns why. A holder that cannot renew for
    /// the Lease's duration must stop leading (another replica may take over then).
    pub async fn keep(&self) -> String {
        let mut failing_since: Option<std::time::Instant> = None;
        loop {
            tokio::time::sleep(RENEW_EVERY).await;
            match self.try_hold().await {
                Ok(None) => failing_since = None,
                Ok(Some(other)) => return format!("replica {other} took the leader Lease"),
                Err(e) => {
                    let since = *failing_since.get_or_insert_with(std::time::Instant::now);
                    tracing::warn!(error = %e, "cannot renew the leader Lease");
                    // Stop before the Lease can expire under another candidate.
                    if since.elapsed() > Duration::from_secs(LEASE_SECONDS as u64) - RENEW_EVERY * 2
                    {
                        return format!("the leader Lease could not be renewed: {e}");
                    }
                }
            }
        }
    }

    /// Step down: the Lease is given up (the next candidate takes it at its next try)
    /// and the leader label removed.
    pub async fn release(&self) {
        self.label(false).await;
        if let Ok(Some(mut lease)) = self.leases.get_opt(&self.name).await {
            let spec = lease.spec.get_or_insert_with(Default::default);
            if spec.holder_identity.as_deref() == Some(self.holder.as_str()) {
                spec.holder_identity = None;
                spec.renew_time = None;
                if let Err(e) = self
                    .leases
                    .replace(&self.name, &PostParams::default(), &lease)
                    .await
                {
                    tracing::warn!(error = %e, "cannot release the leader Lease");
                } else {
                    tracing::info!(lease = %self.name, "released the leader Lease");
                }
            }
        }
    }

    async fn label(&self, leader: bool) {
        let value = if leader {
            serde_json::json!("true")
        } else {
            serde_json::Value::Null
        };
        let patch = serde_json::json!({ "metadata": { "labels": { LEADER_LABEL: value } } });
        if let Err(e) = self
            .pods
            .patch(&self.holder, &PatchParams::default(), &Patch::Merge(&patch))
            .await
        {
            tracing::warn!(pod = %self.holder, error = %e, "cannot label this pod as the leader");
        }
    }
}
