//! The job's durable state: what an orchestrator started again needs to continue a render
//! phase where the last one stopped, kept on the job's first ray-queue shard (the shards
//! already hold the bags, and outlive the operator).
//!
//! The journal is a [`JournalSnapshot`] (the bags in the system at one point, the path
//! counts, the allocation) under [`SNAPSHOT_KEY`] and, under [`ACKS_KEY`], every
//! acknowledgement accepted after it. The job state emits [`Record`]s in the order it
//! makes its changes; one [`Writer`] writes them in that order, so whatever reaches the
//! shard is the state after a prefix of the accepted acknowledgements. A worker's
//! acknowledgement is answered only once its record is written: a bag the worker then
//! deletes is consumed in the journal too, and an acknowledgement that was not written
//! is simply redone (its bags are still on their shards; its outputs become orphans
//! under ids no later worker uses, see [`EPOCH_KEY`]).
//!
//! Replaying gives the bags in the system: the snapshot's, plus those produced, minus
//! those consumed — except sample bags, which stay: the film is rebuilt from them by
//! the Accum workers of the new orchestrator (the films of the old one are not trusted:
//! they may hold samples of acknowledgements that were never written).

use prost::Message;
use rayfarm_proto::shards::{ShardError, Shards};
use rayfarm_proto::v1::{AckRequest, BagMeta, JournalSnapshot};
use rayfarm_render::distributed::service::Service;
use rayfarm_render::prepared::Manifest;
use std::collections::BTreeMap;
use tokio::sync::{mpsc, watch};

/// The snapshot of the render phase.
pub const SNAPSHOT_KEY: &str = "rf:journal:snapshot";
/// The acknowledgements accepted after the snapshot, oldest first.
pub const ACKS_KEY: &str = "rf:journal:acks";
/// How many orchestrators ran this job: each numbers its workers from `epoch << 14`, so
/// that bag ids (the worker id in their top bits) never repeat across restarts.
pub const EPOCH_KEY: &str = "rf:journal:epoch";
/// The shard holding the journal.
const SHARD: usize = 0;
/// Worker ids of one orchestrator: `epoch << EPOCH_SHIFT` on (bag ids hold 23 bits of it).
pub const EPOCH_SHIFT: u32 = 14;

/// Why the journal could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    /// The shard holding it failed.
    #[error("the job's journal: {0}")]
    Shard(#[from] ShardError),
    /// A record does not decode.
    #[error("the job's journal is damaged ({key}, entry {index}): {msg}")]
    Damaged {
        /// The key.
        key: &'static str,
        /// Which entry.
        index: usize,
        /// Why.
        msg: String,
    },
}

/// One change to the durable state.
#[derive(Clone, Debug, PartialEq)]
pub enum Record {
    /// The whole state of the phase; replaces the journal.
    Snapshot(JournalSnapshot),
    /// An accepted acknowledgement.
    Ack(AckRequest),
}

/// What a journal holds: the render phase to continue.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Resume {
    /// The last snapshot.
    pub snapshot: JournalSnapshot,
    /// The acknowledgements after it.
    pub acks: Vec<AckRequest>,
}

impl Resume {
    /// Replay `records` (as the state emitted them) into what a restart would read:
    /// what the tests check the shard round trip against.
    pub fn replay(records: &[Record]) -> Option<Resume> {
        let mut r: Option<Resume> = None;
        for rec in records {
            match rec {
                Record::Snapshot(s) => {
                    r = Some(Resume {
                        snapshot: s.clone(),
                        acks: Vec::new(),
                    })
                }
                Record::Ack(a) => {
                    if let Some(r) = r.as_mut() {
                        r.acks.push(a.clone())
                    }
                }
            }
        }
        r
    }

    /// The bags in the system after the journal, by id: the snapshot's, plus those
    /// produced, minus those consumed, sample bags (bound for Accum) kept.
    pub fn bags(&self) -> Vec<BagMeta> {
        let mut live: BTreeMap<u64, BagMeta> = self
            .snapshot
            .bags
            .iter()
            .map(|b| (b.id, b.clone()))
            .collect();
        let accum = Service::Accum.to_string();
        for a in &self.acks {
            for b in &a.produced {
                live.insert(b.id, b.clone());
            }
            for id in &a.bags {
                if live.get(id).is_some_and(|b| b.service != accum) {
                    live.remove(id);
                }
            }
        }
        live.into_values().collect()
    }

    /// Paths generated and finished after the journal.
    pub fn paths(&self) -> (u64, u64) {
        self.acks.iter().fold(
            (self.snapshot.paths_generated, self.snapshot.paths_finished),
            |(g, f), a| (g + a.paths_generated, f + a.paths_finished),
        )
    }

    /// The allocation's workers.
    pub fn workers(&self) -> Vec<Vec<Service>> {
        self.snapshot
            .workers
            .iter()
            .map(|w| {
                w.split('+')
                    .filter(|s| !s.is_empty())
                    .filter_map(Service::parse)
                    .collect()
            })
            .collect()
    }
}

/// What the render manifest is, as the journal's fingerprint: a journal is resumed only
/// by the job that wrote it (a spec changed since starts over).
pub fn fingerprint(m: &Manifest) -> u64 {
    let bytes = serde_json::to_vec(m).unwrap_or_default();
    xxhash_rust::xxh3::xxh3_64(&bytes)
}

/// Read the journal for a job rendering `fingerprint` and open a new epoch. A journal of
/// another job is deleted. Returns what to resume (if anything) and the epoch.
pub async fn load(
    shards: &Shards,
    fingerprint: u64,
) -> Result<(Option<Resume>, u64), JournalError> {
    let epoch = shards.incr(SHARD, EPOCH_KEY).await?;
    let Some(bytes) = shards.get_raw(SHARD, SNAPSHOT_KEY).await? else {
        return Ok((None, epoch));
    };
    let snapshot =
        JournalSnapshot::decode(bytes.as_slice()).map_err(|e| JournalError::Damaged {
            key: SNAPSHOT_KEY,
            index: 0,
            msg: e.to_string(),
        })?;
    if snapshot.fingerprint != fingerprint {
        tracing::info!("the journal on the shards is another job's: starting over");
        shards.delete_keys(SHARD, &[SNAPSHOT_KEY, ACKS_KEY]).await?;
        return Ok((None, epoch));
    }
    let mut acks = Vec::new();
    for (index, b) in shards.read_list(SHARD, ACKS_KEY).await?.iter().enumerate() {
        acks.push(
            AckRequest::decode(b.as_slice()).map_err(|e| JournalError::Damaged {
                key: ACKS_KEY,
                index,
                msg: e.to_string(),
            })?,
        );
    }
    Ok((Some(Resume { snapshot, acks }), epoch))
}

/// The state's end of the journal: records go out numbered, in order.
pub struct Outbox {
    tx: mpsc::UnboundedSender<(u64, Record)>,
    seq: u64,
}

impl Outbox {
    /// An outbox and the receiving end the writer (or a test) reads in order.
    pub fn channel() -> (Outbox, mpsc::UnboundedReceiver<(u64, Record)>) {
        let (tx, rx) = mpsc::unbounded_channel();
        (Outbox { tx, seq: 0 }, rx)
    }

    /// Send `r`; its sequence number.
    pub fn send(&mut self, r: Record) -> u64 {
        self.seq += 1;
        let _ = self.tx.send((self.seq, r));
        self.seq
    }
}

/// Applies a batch of records if the journal's epoch is still the writer's: ARGV[1] the
/// epoch, then pairs of `S` (snapshot: replaces the journal) or `A` (acknowledgement).
const WRITE_SCRIPT: &str = r"
if redis.call('GET', KEYS[1]) ~= ARGV[1] then
  return redis.error_reply('FENCED a newer orchestrator owns this journal')
end
for i = 2, #ARGV, 2 do
  if ARGV[i] == 'S' then
    redis.call('SET', KEYS[2], ARGV[i + 1])
    redis.call('DEL', KEYS[3])
  else
    redis.call('RPUSH', KEYS[3], ARGV[i + 1])
  end
end
return 1
";

fn fenced(e: &ShardError) -> bool {
    e.to_string().contains("FENCED")
}

/// How far the writer got: the last record written, or why it stopped.
pub type Flushed = Result<u64, String>;

/// The journal's writer: one task writing records in order on the journal's shard.
pub struct Writer {
    flushed: watch::Receiver<Flushed>,
}

impl Writer {
    /// Start writing to `shards` as the orchestrator of `epoch`; the outbox the state
    /// sends into. Writes are fenced: once a later orchestrator opened its epoch on the
    /// same shards (an operator replica that took over while this one still ran),
    /// nothing more is written here and the job fails in this process.
    pub fn spawn(shards: Shards, epoch: u64) -> (Writer, Outbox) {
        let (outbox, mut rx) = Outbox::channel();
        let (done, flushed) = watch::channel(Ok(0));
        tokio::spawn(async move {
            let mut batch = Vec::new();
            while let Some(first) = rx.recv().await {
                batch.clear();
                batch.push(first);
                while let Ok(r) = rx.try_recv() {
                    batch.push(r);
                }
                let last = batch.last().map_or(0, |r| r.0);
                let mut cmd = redis::cmd("EVAL");
                cmd.arg(WRITE_SCRIPT)
                    .arg(3)
                    .arg(EPOCH_KEY)
                    .arg(SNAPSHOT_KEY)
                    .arg(ACKS_KEY)
                    .arg(epoch);
                for (_, r) in &batch {
                    match r {
                        Record::Snapshot(s) => cmd.arg("S").arg(s.encode_to_vec()),
                        Record::Ack(a) => cmd.arg("A").arg(a.encode_to_vec()),
                    };
                }
                // The connection retries by itself; a write that still fails fails the
                // job (nothing after it could be made durable).
                let mut result = shards.query::<i64>(SHARD, &cmd).await;
                if matches!(&result, Err(e) if !fenced(e)) {
                    tokio::time::sleep(std::time::Duration::from_millis(500)).await;
                    result = shards.query::<i64>(SHARD, &cmd).await;
                }
                match result {
                    Ok(_) => {
                        let _ = done.send(Ok(last));
                    }
                    Err(e) if fenced(&e) => {
                        let _ = done.send(Err(
                            "another orchestrator took over this job (a newer epoch on its shards): this one stops".into(),
                        ));
                        return;
                    }
                    Err(e) => {
                        let _ = done.send(Err(format!("writing the job's journal: {e}")));
                        return;
                    }
                }
            }
        });
        (Writer { flushed }, outbox)
    }

    /// Wait until record `seq` is written (or the writer failed).
    pub async fn written(&self, seq: u64) -> Result<(), String> {
        let mut rx = self.flushed.clone();
        let r = rx
            .wait_for(|f| f.as_ref().map_or(true, |&n| n >= seq))
            .await
            .map_err(|_| "the journal's writer stopped".to_string())?;
        r.clone().map(|_| ())
    }

    /// Why the writer stopped, if it did.
    pub fn failure(&self) -> Option<String> {
        self.flushed.borrow().clone().err()
    }
}
