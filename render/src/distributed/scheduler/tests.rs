//! Unit tests of the bag scheduler.

use super::*;
use Service::{Accum, Shade, Trace};

fn bag(id: BagId, dest: Service, bytes: u64) -> BagMeta {
    BagMeta {
        id,
        dest,
        records: 2,
        rays: 3,
        raw_bytes: bytes * 2,
        bytes,
    }
}

fn inbox(o: &BagScheduler, w: WorkerId) -> Vec<BagId> {
    o.worker(w).unwrap().inbox
}

/// Takes, acks and idles every worker until nothing is left.
fn drain(o: &mut BagScheduler, ws: &[WorkerId]) {
    for &w in ws {
        while let Some(b) = o.take(w).unwrap() {
            o.ack(w, b.id).unwrap();
        }
        o.idle(w).unwrap();
    }
}

#[test]
fn least_loaded_spreads_by_bytes() {
    let mut o = BagScheduler::new(10);
    let ws: Vec<_> = (0..3).map(|_| o.add_worker(vec![Trace(0)])).collect();
    o.submit(None, bag(1, Trace(0), 300)).unwrap(); // w0: 300
    o.submit(None, bag(2, Trace(0), 100)).unwrap(); // w1: 100
    o.submit(None, bag(3, Trace(0), 100)).unwrap(); // w2: 100
    o.submit(None, bag(4, Trace(0), 100)).unwrap(); // tie 100/100 → w1: 200
    o.submit(None, bag(5, Trace(0), 100)).unwrap(); // w2: 200
    o.submit(None, bag(6, Trace(0), 100)).unwrap(); // w1: 300 (tie, smaller id)
    o.submit(None, bag(7, Trace(0), 50)).unwrap(); // w2: 250
    o.submit(None, bag(8, Trace(0), 10)).unwrap(); // w2: 260
    assert_eq!(inbox(&o, ws[0]), vec![1]);
    assert_eq!(inbox(&o, ws[1]), vec![2, 4, 6]);
    assert_eq!(inbox(&o, ws[2]), vec![3, 5, 7, 8]);
    let loads: Vec<u64> = ws
        .iter()
        .map(|&w| o.worker(w).unwrap().load_bytes)
        .collect();
    assert_eq!(loads, vec![300, 300, 260]);
    // In-hand bags still count; acking frees load.
    assert_eq!(o.take(ws[0]).unwrap().unwrap().id, 1);
    o.submit(None, bag(9, Trace(0), 1)).unwrap();
    assert_eq!(inbox(&o, ws[2]), vec![3, 5, 7, 8, 9]);
    o.ack(ws[0], 1).unwrap();
    o.submit(None, bag(10, Trace(0), 1)).unwrap();
    assert_eq!(inbox(&o, ws[0]), vec![10]);
}

#[test]
fn only_hosts_get_bags_and_multi_service_load_counts() {
    let mut o = BagScheduler::new(4);
    let t = o.add_worker(vec![Trace(0)]);
    let ts = o.add_worker(vec![Trace(0), Shade]);
    let a = o.add_worker(vec![Accum]);
    o.submit(None, bag(1, Shade, 1000)).unwrap(); // only ts hosts Shade
    o.submit(None, bag(2, Trace(0), 10)).unwrap(); // ts is loaded by Shade → t
    o.submit(None, bag(3, Trace(0), 10)).unwrap(); // t has 10, ts 1000 → t
    o.submit(None, bag(4, Accum, 10)).unwrap();
    assert_eq!(inbox(&o, t), vec![2, 3]);
    assert_eq!(inbox(&o, ts), vec![1]);
    assert_eq!(inbox(&o, a), vec![4]);
    assert_eq!(o.take(a).unwrap().unwrap().dest, Accum);
    assert_eq!(o.take(a).unwrap(), None);
}

#[test]
fn inbox_depth_respected() {
    let mut o = BagScheduler::new(2);
    let w = o.add_worker(vec![Shade]);
    for i in 0..5 {
        o.submit(None, bag(i, Shade, 10)).unwrap();
    }
    assert_eq!(inbox(&o, w).len(), 2);
    assert_eq!(o.queued(Shade), 3);
    assert!(o.has_work_for(w));
    assert_eq!(o.take(w).unwrap().unwrap().id, 0);
    assert_eq!(inbox(&o, w), vec![1]); // refilled at the next assignment
    assert_eq!(o.take(w).unwrap().unwrap().id, 1);
    assert_eq!(inbox(&o, w), vec![2]);
    o.ack(w, 0).unwrap(); // assignment on ack fills the free slot
    assert_eq!(inbox(&o, w), vec![2, 3]);
    assert_eq!(o.queued(Shade), 1);
    assert_eq!(BagScheduler::new(0).inbox_depth, 1);
}

#[test]
fn completion_is_exact() {
    let mut o = BagScheduler::new(1);
    let w = o.add_worker(vec![Trace(0)]);
    let v = o.add_worker(vec![Accum]);
    assert_eq!(o.status(), JobStatus::Running); // workers not idle yet
    o.paths_generated(5);
    o.submit(None, bag(1, Trace(0), 10)).unwrap();
    o.submit(None, bag(2, Trace(0), 10)).unwrap();
    o.idle(w).unwrap();
    o.idle(v).unwrap();
    assert_eq!(o.status(), JobStatus::Running); // one in inbox, one queued
    let b = o.take(w).unwrap().unwrap();
    assert!(!o.worker(w).unwrap().idle);
    assert!(o.idle(w).is_err()); // holds a bag
    o.submit(Some(w), bag(3, Accum, 4)).unwrap();
    o.ack(w, b.id).unwrap();
    let b = o.take(w).unwrap().unwrap();
    o.ack(w, b.id).unwrap();
    assert_eq!(o.take(w).unwrap(), None);
    o.idle(w).unwrap();
    assert_eq!(o.status(), JobStatus::Running); // bag 3 in v's inbox
    let b = o.take(v).unwrap().unwrap();
    assert_eq!(o.status(), JobStatus::Running); // in hand, v busy
    o.ack(v, b.id).unwrap();
    o.paths_finished(5);
    assert_eq!(o.status(), JobStatus::Running); // v not idle yet
    o.idle(v).unwrap();
    assert_eq!(o.status(), JobStatus::Complete);
    let st = o.stats();
    assert_eq!(st.total.bags_submitted, 3);
    assert_eq!(st.total.bags_processed, 3);
    assert_eq!(st.services["trace[0]"].bytes, 20);
    assert_eq!(st.services["accum"].rays, 3);
    assert_eq!(st.workers[&w].bags_processed, 2);
    assert_eq!(st.workers[&w].records, 4);
    assert_eq!(st.workers[&w].bags_submitted, 1);
}

#[test]
fn quiet_with_mismatched_counts_fails() {
    let mut o = BagScheduler::new(1);
    let w = o.add_worker(vec![Shade]);
    o.paths_generated(10);
    o.paths_finished(7);
    o.submit(None, bag(1, Shade, 1)).unwrap();
    drain(&mut o, &[w]);
    let JobStatus::Failed(msg) = o.status() else {
        panic!("expected failure")
    };
    assert!(
        msg.contains("10 paths generated") && msg.contains("7 finished"),
        "{msg}"
    );
    o.paths_finished(3);
    assert_eq!(o.status(), JobStatus::Complete);
}

#[test]
fn fail_names_bag_in_hex_and_first_wins() {
    let mut o = BagScheduler::new(4);
    let w = o.add_worker(vec![Shade]);
    o.submit(None, bag(0xabc, Shade, 1)).unwrap();
    o.submit(None, bag(0xdef, Shade, 1)).unwrap();
    let b = o.take(w).unwrap().unwrap();
    o.fail(w, b.id, "corrupt").unwrap();
    let b2 = o.take(w).unwrap().unwrap();
    o.fail(w, b2.id, "also bad").unwrap();
    let want = format!("bag {:016x} failed on worker {w}: corrupt", 0xabc);
    assert_eq!(o.status(), JobStatus::Failed(want));
    assert_eq!(o.stats().failed_bags, vec![0xabc, 0xdef]);
    assert_eq!(o.stats().services["shade"].bags_failed, 2);
}

#[test]
fn remove_worker_requeues_at_front() {
    let mut o = BagScheduler::new(2);
    let a = o.add_worker(vec![Trace(1)]);
    for i in 1..=3 {
        o.submit(None, bag(i, Trace(1), 10)).unwrap();
    }
    assert_eq!(o.take(a).unwrap().unwrap().id, 1); // in hand: 1, inbox: 2, queued: 3
    assert_eq!(inbox(&o, a), vec![2]);
    o.submit(None, bag(4, Trace(1), 10)).unwrap(); // assignment moves 3 to the inbox
    assert_eq!(inbox(&o, a), vec![2, 3]);
    assert_eq!(o.queued(Trace(1)), 1);
    assert_eq!(o.remove_worker(a), vec![1, 2, 3]);
    assert_eq!(o.queued(Trace(1)), 4);
    assert!(o.remove_worker(a).is_empty());
    assert_eq!(o.take(a), Err(SchedulerError::UnknownWorker(a)));
    let b = o.add_worker(vec![Trace(1)]);
    let got: Vec<BagId> = std::iter::from_fn(|| {
        let bag = o.take(b).unwrap()?;
        o.ack(b, bag.id).unwrap();
        Some(bag.id)
    })
    .collect();
    assert_eq!(got, vec![1, 2, 3, 4]);
    o.idle(b).unwrap();
    assert_eq!(o.status(), JobStatus::Complete);
}

#[test]
fn bad_calls_are_errors() {
    let mut o = BagScheduler::new(1);
    let w = o.add_worker(vec![Shade]);
    assert_eq!(o.ack(99, 1), Err(SchedulerError::UnknownWorker(99)));
    assert_eq!(o.idle(99), Err(SchedulerError::UnknownWorker(99)));
    assert!(!o.has_work_for(99));
    o.submit(None, bag(7, Shade, 1)).unwrap();
    let e = o.ack(w, 7).unwrap_err(); // assigned, not taken
    assert_eq!(e, SchedulerError::NotInHand { worker: w, bag: 7 });
    assert_eq!(
        e.to_string(),
        format!("bag 0000000000000007 is not in the hand of worker {w}")
    );
    assert_eq!(
        o.submit(None, bag(7, Shade, 1)),
        Err(SchedulerError::DuplicateBag(7))
    );
    o.take(w).unwrap().unwrap();
    o.ack(w, 7).unwrap();
    assert_eq!(
        o.ack(w, 7),
        Err(SchedulerError::NotInHand { worker: w, bag: 7 })
    );
    assert_eq!(
        o.fail(w, 7, "x"),
        Err(SchedulerError::NotInHand { worker: w, bag: 7 })
    );
    let e = o.submit(None, bag(8, Trace(2), 1)).unwrap_err();
    assert_eq!(e, SchedulerError::NoWorkerFor(Trace(2)));
    assert_eq!(e.to_string(), "no worker hosts service trace[2]");
    assert_eq!(
        o.submit(Some(42), bag(9, Shade, 1)),
        Err(SchedulerError::UnknownWorker(42))
    );
    o.remove_worker(w);
    assert_eq!(
        o.submit(None, bag(10, Shade, 1)),
        Err(SchedulerError::NoWorkerFor(Shade))
    );
}

#[test]
fn a_paging_workers_cold_services_wait_then_go_to_it_one_queue_at_a_time() {
    let mut o = BagScheduler::new(2);
    let w = o.add_worker(vec![Trace(0), Trace(1), Trace(2)]);
    o.set_cold(w, [Trace(1), Trace(2)].into_iter().collect())
        .unwrap();
    o.submit(None, bag(2, Trace(0), 10)).unwrap();
    o.submit(None, bag(5, Trace(0), 10)).unwrap();
    assert_eq!(o.take(w).unwrap().unwrap().id, 2);
    // Busy: the cold services' bags wait, though they came first.
    for (id, t) in [(1, 1), (3, 2), (4, 2), (6, 2)] {
        o.submit(None, bag(id, Trace(t), 10)).unwrap();
    }
    assert_eq!(inbox(&o, w), vec![5]);
    o.ack(w, 2).unwrap();
    assert_eq!(inbox(&o, w), vec![5]);
    assert_eq!(o.take(w).unwrap().unwrap().id, 5);
    o.ack(w, 5).unwrap();
    // Out of work: the longest cold queue, trace[2]'s, as a whole; then trace[1]'s.
    assert_eq!(inbox(&o, w), vec![3, 4]);
    for b in [3, 4] {
        assert_eq!(o.take(w).unwrap().unwrap().id, b);
        o.ack(w, b).unwrap();
    }
    assert_eq!(inbox(&o, w), vec![6], "trace[2] is loaded now");
    assert_eq!(o.take(w).unwrap().unwrap().id, 6);
    o.ack(w, 6).unwrap();
    assert_eq!(inbox(&o, w), vec![1]);
    assert_eq!(o.take(w).unwrap().unwrap().id, 1);
    o.ack(w, 1).unwrap();
    // Another host that holds a service loaded takes its bags while this one is cold.
    let warm = o.add_worker(vec![Trace(1)]);
    o.set_cold(w, [Trace(1)].into_iter().collect()).unwrap();
    o.submit(None, bag(7, Trace(0), 10)).unwrap();
    assert_eq!(o.take(w).unwrap().unwrap().id, 7);
    o.submit(None, bag(8, Trace(1), 10)).unwrap();
    assert_eq!(inbox(&o, warm), vec![8]);
    assert_eq!(
        o.set_cold(99, BTreeSet::new()),
        Err(SchedulerError::UnknownWorker(99))
    );
}
