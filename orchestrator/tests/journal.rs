//! The job's journal on a real Redis shard: what one orchestrator wrote is what the next
//! one reads, and once the next one opened its epoch the first can write nothing more.

use rayfarm_orchestrator::cluster::RedisServer;
use rayfarm_orchestrator::journal::{Record, Resume, Writer, load};
use rayfarm_proto::shards::Shards;
use rayfarm_proto::v1::{AckRequest, BagMeta, JournalSnapshot};
use std::time::Duration;

fn meta(id: u64, service: &str) -> BagMeta {
    BagMeta {
        id,
        service: service.into(),
        records: 1,
        rays: 1,
        raw_bytes: 64,
        bytes: 32,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_journal_is_read_back_as_written_and_fenced_by_the_next_epoch() {
    let redis = RedisServer::start("journal-test").expect("redis-server");
    let shards = Shards::connect(std::slice::from_ref(&redis.url), Duration::from_secs(5))
        .await
        .unwrap();
    let fingerprint = 0xfeed;
    let (none, epoch) = load(&shards, fingerprint).await.unwrap();
    assert!(none.is_none());
    assert_eq!(epoch, 1);
    let (writer, mut outbox) = Writer::spawn(shards.clone(), epoch);
    let records = vec![
        Record::Snapshot(JournalSnapshot {
            job_id: 77,
            fingerprint,
            workers: vec!["trace[0]+accum".into(), "trace[0]+trace[1]".into()],
            bags: vec![meta(1 << 63, "trace[0]"), meta((1 << 63) | 1, "trace[0]")],
            paths_generated: 0,
            paths_finished: 0,
            // A render in chunks: the chunk in the system and the seconds rendered.
            chunk_start: 2,
            chunk_end: 3,
            render_seconds: 12.5,
        }),
        Record::Ack(AckRequest {
            worker_id: 16384,
            job_id: 77,
            bags: vec![1 << 63],
            produced: vec![
                meta(16384 << 40, "trace[1]"),
                meta((16384 << 40) | 1, "accum"),
            ],
            paths_generated: 256,
            paths_finished: 100,
            error: String::new(),
            cold_treelets: vec![3, 5],
        }),
        Record::Ack(AckRequest {
            worker_id: 16385,
            job_id: 77,
            bags: vec![(16384 << 40) | 1],
            ..Default::default()
        }),
    ];
    let mut last = 0;
    for r in &records {
        last = outbox.send(r.clone());
    }
    writer.written(last).await.unwrap();
    // The next orchestrator reads exactly that, and opens epoch 2.
    let (resume, epoch2) = load(&shards, fingerprint).await.unwrap();
    let resume = resume.expect("a journal");
    assert_eq!(epoch2, 2);
    assert_eq!(Some(&resume), Resume::replay(&records).as_ref());
    let live: Vec<u64> = resume.bags().iter().map(|b| b.id).collect();
    // The second camera bag, the ray bag, and the sample bag (sample bags stay).
    assert_eq!(live, vec![16384 << 40, (16384 << 40) | 1, (1 << 63) | 1]);
    assert_eq!(resume.paths(), (256, 100));
    assert_eq!(resume.workers().len(), 2);
    // The first orchestrator, still running, can no longer write.
    let seq = outbox.send(Record::Ack(AckRequest {
        worker_id: 16384,
        job_id: 77,
        bags: vec![(1 << 63) | 1],
        ..Default::default()
    }));
    let err = writer.written(seq).await.unwrap_err();
    assert!(err.contains("another orchestrator took over"), "{err}");
    let (again, _) = load(&shards, fingerprint).await.unwrap();
    assert_eq!(
        again.expect("journal").acks.len(),
        2,
        "the fenced write changed nothing"
    );
    // A journal of another job (the spec changed) is not resumed, and is gone.
    let (other, _) = load(&shards, 0xbeef).await.unwrap();
    assert!(other.is_none());
    let (gone, _) = load(&shards, fingerprint).await.unwrap();
    assert!(gone.is_none());
}
