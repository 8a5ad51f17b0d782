//! The ray-queue shards: plain Redis servers that hold bag payloads by key. A bag's shard
//! is chosen by hashing its id, so producer and consumer find it without asking anyone.
//!
//! A bag is written once under `rf:{job}:{id}` by the worker that made it, read by the
//! worker it is assigned to, and deleted only after that worker's acknowledgement was
//! accepted: a worker that dies in between leaves the payload in place for the next one.
//! Every call has a deadline, so an unreachable shard is an error, never a hang.

use redis::AsyncCommands;
use redis::aio::{ConnectionManager, ConnectionManagerConfig};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Why a shard operation failed; names the shard.
#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    /// The URL does not parse.
    #[error("ray-queue shard '{url}': {msg}")]
    Url {
        /// The URL as given.
        url: String,
        /// Why.
        msg: String,
    },
    /// The shard did not answer in time or refused the command.
    #[error("ray-queue shard {url} is unreachable: {msg}")]
    Unreachable {
        /// The shard.
        url: String,
        /// The Redis error or the deadline.
        msg: String,
    },
    /// The shard answers, but it is another Redis server than the one the job started
    /// with (its `run_id` changed: a restarted process, or a replaced pod at the same
    /// address): whatever it held is gone.
    #[error("ray-queue shard {url} restarted (its run_id changed) and lost the bags it held")]
    Restarted {
        /// The shard.
        url: String,
    },
    /// A bag that must be on its shard is not.
    #[error("bag {id:016x} is missing from ray-queue shard {url}")]
    Missing {
        /// The shard.
        url: String,
        /// The bag.
        id: u64,
    },
}

/// Which of `n` shards holds bag `id` (splitmix64 finaliser: ids are sequential).
pub fn shard_of(id: u64, n: usize) -> usize {
    let mut z = id.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 31;
    (z % n.max(1) as u64) as usize
}

/// The key of bag `id` of job `job`.
pub fn bag_key(job: u64, id: u64) -> String {
    format!("rf:{job:016x}:{id:016x}")
}

/// The key pattern of every key of job `job`.
pub fn job_pattern(job: u64) -> String {
    format!("rf:{job:016x}:*")
}

/// A shard URL fit for messages: the password (user info) is dropped.
pub fn redact(url: &str) -> String {
    match url.split_once("://") {
        Some((scheme, rest)) => match rest.split_once('@') {
            Some((_, host)) => format!("{scheme}://{host}"),
            None => url.to_string(),
        },
        None => url.to_string(),
    }
}

/// Traffic counters of one shard, from `INFO`.
#[derive(Clone, Debug, Default)]
pub struct ShardInfo {
    /// Bytes received from clients.
    pub net_input_bytes: u64,
    /// Bytes sent to clients.
    pub net_output_bytes: u64,
    /// CPU seconds (user + system) of the server.
    pub cpu_seconds: f64,
    /// Memory in use.
    pub used_memory: u64,
}

/// Connections to every shard of a job.
#[derive(Clone)]
pub struct Shards {
    urls: Vec<String>,
    conns: Vec<ConnectionManager>,
    deadline: Duration,
    /// Each shard's `run_id` as first seen by [`Shards::ping`] (shared by clones).
    run_ids: Arc<Mutex<Vec<Option<String>>>>,
}

impl Shards {
    /// Connect to every shard; fails naming the first shard that does not answer within
    /// `deadline`.
    pub async fn connect(urls: &[String], deadline: Duration) -> Result<Shards, ShardError> {
        let mut conns = Vec::with_capacity(urls.len());
        for url in urls {
            let client = redis::Client::open(url.as_str()).map_err(|e| ShardError::Url {
                url: redact(url),
                msg: e.to_string(),
            })?;
            let cfg = ConnectionManagerConfig::new()
                .set_connection_timeout(Some(deadline))
                .set_response_timeout(Some(deadline))
                .set_number_of_retries(2)
                .set_max_delay(Duration::from_millis(500));
            let fut = client.get_connection_manager_with_config(cfg);
            let conn = tokio::time::timeout(deadline, fut)
                .await
                .map_err(|_| unreachable(&redact(url), "no answer to connect"))?
                .map_err(|e| unreachable(&redact(url), &e.to_string()))?;
            conns.push(conn);
        }
        if conns.is_empty() {
            return Err(ShardError::Url {
                url: String::new(),
                msg: "no ray-queue shard given".into(),
            });
        }
        Ok(Shards {
            urls: urls.iter().map(|u| redact(u)).collect(),
            run_ids: Arc::new(Mutex::new(vec![None; conns.len()])),
            conns,
            deadline,
        })
    }

    /// Number of shards.
    pub fn len(&self) -> usize {
        self.conns.len()
    }

    /// Whether there is no shard (never, once connected).
    pub fn is_empty(&self) -> bool {
        self.conns.is_empty()
    }

    /// Shard URLs (without passwords).
    pub fn urls(&self) -> &[String] {
        &self.urls
    }

    async fn timed<T>(
        &self,
        shard: usize,
        f: impl std::future::Future<Output = redis::RedisResult<T>>,
    ) -> Result<T, ShardError> {
        match tokio::time::timeout(self.deadline, f).await {
            Ok(Ok(v)) => Ok(v),
            Ok(Err(e)) => Err(unreachable(&self.urls[shard], &e.to_string())),
            Err(_) => Err(unreachable(
                &self.urls[shard],
                &format!("no answer within {:?}", self.deadline),
            )),
        }
    }

    fn group<T>(&self, items: impl IntoIterator<Item = (u64, T)>) -> Vec<Vec<(u64, T)>> {
        let mut by: Vec<Vec<(u64, T)>> = (0..self.len()).map(|_| Vec::new()).collect();
        for (id, x) in items {
            by[shard_of(id, self.len())].push((id, x));
        }
        by
    }

    /// Store bags (one pipelined `SET` per shard).
    pub async fn put_bags(&self, job: u64, bags: Vec<(u64, Vec<u8>)>) -> Result<(), ShardError> {
        for (s, group) in self.group(bags).into_iter().enumerate() {
            if group.is_empty() {
                continue;
            }
            let mut p = redis::pipe();
            for (id, bytes) in group {
                p.set(bag_key(job, id), bytes).ignore();
            }
            let mut c = self.conns[s].clone();
            self.timed(s, p.query_async::<()>(&mut c)).await?;
        }
        Ok(())
    }

    /// Fetch bags, in the order asked; a bag that is not on its shard is an error.
    pub async fn get_bags(&self, job: u64, ids: &[u64]) -> Result<Vec<Vec<u8>>, ShardError> {
        let mut out: Vec<Option<Vec<u8>>> = vec![None; ids.len()];
        let groups = self.group(ids.iter().copied().enumerate().map(|(i, id)| (id, i)));
        for (s, group) in groups.into_iter().enumerate() {
            if group.is_empty() {
                continue;
            }
            let keys: Vec<String> = group.iter().map(|(id, _)| bag_key(job, *id)).collect();
            let mut c = self.conns[s].clone();
            let vals: Vec<Option<Vec<u8>>> = if keys.len() == 1 {
                vec![self.timed(s, c.get(&keys[0])).await?]
            } else {
                self.timed(s, c.mget(&keys)).await?
            };
            for ((id, i), v) in group.into_iter().zip(vals) {
                out[i] = Some(v.ok_or_else(|| ShardError::Missing {
                    url: self.urls[s].clone(),
                    id,
                })?);
            }
        }
        Ok(out.into_iter().map(|v| v.unwrap_or_default()).collect())
    }

    /// Delete bags (after their acknowledgement was accepted, or when it was refused,
    /// for the bags that were produced in vain).
    pub async fn delete_bags(&self, job: u64, ids: &[u64]) -> Result<(), ShardError> {
        for (s, group) in self
            .group(ids.iter().map(|&id| (id, ())))
            .into_iter()
            .enumerate()
        {
            if group.is_empty() {
                continue;
            }
            let keys: Vec<String> = group.iter().map(|(id, _)| bag_key(job, *id)).collect();
            let mut c = self.conns[s].clone();
            self.timed(s, c.del::<_, ()>(keys)).await?;
        }
        Ok(())
    }

    /// Store a value under `key` on shard `shard` (films).
    pub async fn put_raw(&self, shard: usize, key: &str, bytes: &[u8]) -> Result<(), ShardError> {
        let mut c = self.conn(shard)?;
        self.timed(shard, c.set::<_, _, ()>(key, bytes)).await
    }

    /// Read the value under `key` on shard `shard`.
    pub async fn get_raw(&self, shard: usize, key: &str) -> Result<Option<Vec<u8>>, ShardError> {
        let mut c = self.conn(shard)?;
        self.timed(shard, c.get(key)).await
    }

    fn conn(&self, shard: usize) -> Result<ConnectionManager, ShardError> {
        self.conns
            .get(shard)
            .cloned()
            .ok_or_else(|| ShardError::Url {
                url: format!("shard #{shard}"),
                msg: format!("there are only {} shards", self.len()),
            })
    }

    /// Run `cmd` on shard `shard` (the orchestrator's journal writes, a script that
    /// checks the writer's epoch and applies a batch of records atomically).
    pub async fn query<T: redis::FromRedisValue>(
        &self,
        shard: usize,
        cmd: &redis::Cmd,
    ) -> Result<T, ShardError> {
        let mut c = self.conn(shard)?;
        self.timed(shard, cmd.query_async::<T>(&mut c)).await
    }

    /// Every element of the list `key` on shard `shard`, read in chunks.
    pub async fn read_list(&self, shard: usize, key: &str) -> Result<Vec<Vec<u8>>, ShardError> {
        const CHUNK: isize = 4096;
        let mut c = self.conn(shard)?;
        let mut out = Vec::new();
        loop {
            let start = out.len() as isize;
            let part: Vec<Vec<u8>> = self
                .timed(shard, c.lrange(key, start, start + CHUNK - 1))
                .await?;
            let n = part.len();
            out.extend(part);
            if (n as isize) < CHUNK {
                return Ok(out);
            }
        }
    }

    /// Increment the counter `key` on shard `shard`; its new value.
    pub async fn incr(&self, shard: usize, key: &str) -> Result<u64, ShardError> {
        let mut c = self.conn(shard)?;
        self.timed(shard, c.incr(key, 1u64)).await
    }

    /// Delete `keys` on shard `shard`.
    pub async fn delete_keys(&self, shard: usize, keys: &[&str]) -> Result<(), ShardError> {
        let mut c = self.conn(shard)?;
        self.timed(shard, c.del::<_, ()>(keys)).await
    }

    /// Check that every shard answers and is still the server it was at the first
    /// check (same `run_id`): names the first that does not answer, or that restarted
    /// (the connection reconnects by itself, so a restarted shard would otherwise look
    /// healthy while the bags it held are gone).
    pub async fn ping(&self) -> Result<(), ShardError> {
        for s in 0..self.len() {
            let mut c = self.conns[s].clone();
            let text: String = self
                .timed(s, redis::cmd("INFO").arg("server").query_async(&mut c))
                .await?;
            let id = parse_run_id(&text);
            let mut ids = self.run_ids.lock().unwrap_or_else(|e| e.into_inner());
            match (&ids[s], id) {
                (Some(first), Some(now)) if *first != now => {
                    return Err(ShardError::Restarted {
                        url: self.urls[s].clone(),
                    });
                }
                (None, now) => ids[s] = now,
                _ => {}
            }
        }
        Ok(())
    }

    /// Delete every key of job `job` on every shard (orphans of refused acknowledgements,
    /// films, the bags of the last phase).
    pub async fn delete_job(&self, job: u64) -> Result<u64, ShardError> {
        let mut n = 0;
        for s in 0..self.len() {
            let mut c = self.conns[s].clone();
            let mut cursor: u64 = 0;
            loop {
                let (next, keys): (u64, Vec<String>) = self
                    .timed(
                        s,
                        redis::cmd("SCAN")
                            .arg(cursor)
                            .arg("MATCH")
                            .arg(job_pattern(job))
                            .arg("COUNT")
                            .arg(1000)
                            .query_async(&mut c),
                    )
                    .await?;
                if !keys.is_empty() {
                    n += keys.len() as u64;
                    self.timed(s, c.del::<_, ()>(keys)).await?;
                }
                if next == 0 {
                    break;
                }
                cursor = next;
            }
        }
        Ok(n)
    }

    /// Traffic and CPU counters of each shard.
    pub async fn info(&self) -> Result<Vec<ShardInfo>, ShardError> {
        let mut out = Vec::new();
        for s in 0..self.len() {
            let mut c = self.conns[s].clone();
            let text: String = self
                .timed(s, redis::cmd("INFO").arg("all").query_async(&mut c))
                .await?;
            out.push(parse_info(&text));
        }
        Ok(out)
    }
}

fn unreachable(url: &str, msg: &str) -> ShardError {
    ShardError::Unreachable {
        url: url.to_string(),
        msg: msg.to_string(),
    }
}

/// The `run_id` of an `INFO` reply: random per Redis process start.
fn parse_run_id(text: &str) -> Option<String> {
    text.lines()
        .find_map(|l| l.trim().strip_prefix("run_id:"))
        .map(str::to_string)
}

/// The counters of an `INFO all` reply that the statistics use.
pub fn parse_info(text: &str) -> ShardInfo {
    let mut i = ShardInfo::default();
    for line in text.lines() {
        let Some((k, v)) = line.trim().split_once(':') else {
            continue;
        };
        match k {
            "total_net_input_bytes" => i.net_input_bytes = v.parse().unwrap_or(0),
            "total_net_output_bytes" => i.net_output_bytes = v.parse().unwrap_or(0),
            "used_memory" => i.used_memory = v.parse().unwrap_or(0),
            "used_cpu_sys" | "used_cpu_user" => i.cpu_seconds += v.parse::<f64>().unwrap_or(0.0),
            _ => {}
        }
    }
    i
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_spread_sequential_ids() {
        let mut count = [0u32; 4];
        for id in 0..4000u64 {
            count[shard_of((7 << 40) | id, 4)] += 1;
        }
        for c in count {
            assert!((800..1200).contains(&c), "{count:?}");
        }
        assert_eq!(shard_of(12345, 1), 0);
    }

    #[test]
    fn passwords_stay_out_of_messages() {
        assert_eq!(
            redact("redis://:secret@127.0.0.1:7000/"),
            "redis://127.0.0.1:7000/"
        );
        assert_eq!(redact("redis://127.0.0.1:7000"), "redis://127.0.0.1:7000");
    }

    #[test]
    fn info_counters_are_read() {
        let i = parse_info(
            "# Stats\r\ntotal_net_input_bytes:1234\r\ntotal_net_output_bytes:99\r\n# CPU\r\nused_cpu_sys:1.5\r\nused_cpu_user:0.25\r\nused_memory:77\r\n",
        );
        assert_eq!(i.net_input_bytes, 1234);
        assert_eq!(i.net_output_bytes, 99);
        assert_eq!(i.used_memory, 77);
        assert!((i.cpu_seconds - 1.75).abs() < 1e-12);
    }
}
