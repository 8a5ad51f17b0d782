//! The job state machine without processes: the tests play the workers. Each simulated
//! worker reads what the orchestrator sent into its channel, processes bags the way the
//! real worker does (camera tiles become sample bags, Accum adds samples to its film and
//! skips a redelivered bag), acknowledges, and commits its film when asked. Orderings
//! the process tests reach only by chance, and some they cannot reach, are scripted.
//!
//! The scene is tiny (40×24, 4 spp: six camera tiles); a second treelet is made by
//! listing the only one twice, which gives a `trace[0] → trace[1] → accum` pipeline (the
//! state machine never reads a treelet, only how many there are).

use super::*;
use crate::journal::{Record as Entry, Resume};
use rayfarm_proto::v1::BagMeta as WireMeta;
use rayfarm_render::distributed::allocate::CostModel;
use rayfarm_render::distributed::bag::open_bag;
use rayfarm_render::distributed::film_bytes::{bands, encode_band};
use rayfarm_render::distributed::job::ProfilePass;
use rayfarm_render::distributed::records::Record;
use rayfarm_render::distributed::worker::{ServiceWork, WorkerStats};
use rayfarm_render::film::PixelBuffer;
use rayfarm_telemetry::metrics::Metrics;
use std::collections::BTreeSet;
use std::sync::{Arc, OnceLock};
use std::time::Duration;
use tokio::sync::mpsc::{UnboundedReceiver, unbounded_channel};

const W: u32 = 40;
const H: u32 = 24;
const SPP: u32 = 4;
const PATHS: u64 = (W * H * SPP) as u64;
/// Camera tiles of the 40×24 film (16×16 tiles).
const TILES: usize = 6;

/// The prepared test scene with `treelets` treelets.
fn manifest(treelets: usize) -> Manifest {
    static BASE: OnceLock<Manifest> = OnceLock::new();
    let base = BASE.get_or_init(|| {
        let text = format!(
            r#"
LookAt 0 0 -5  0 0 0  0 1 0
Camera "perspective" "float fov" [ 45 ]
Film "rgb" "integer xresolution" [ {W} ] "integer yresolution" [ {H} ]
Sampler "independent" "integer pixelsamples" [ {SPP} ]
Integrator "path" "integer maxdepth" [ 3 ]
WorldBegin
LightSource "infinite" "rgb L" [ 1 1 1 ]
Material "diffuse" "rgb reflectance" [ 0.5 0.5 0.5 ]
Shape "trianglemesh" "point3 P" [ -1 -1 0  1 -1 0  0 1 0 ] "integer indices" [ 0 1 2 ]
"#
        );
        let mut diag = rayfarm_render::diag::Diagnostics::default();
        let desc = rayfarm_render::parse::parse_str(
            "test.pbrt",
            &text,
            std::path::Path::new("."),
            &mut diag,
        )
        .expect("parse");
        let (scene, _) = rayfarm_render::builder::build_scene(
            &desc,
            &rayfarm_render::builder::Overrides::default(),
            &mut diag,
        )
        .expect("build");
        rayfarm_render::prepared::prepare(
            &scene,
            "test.pbrt",
            &rayfarm_render::prepared::PrepareOptions {
                treelet_bytes: 1 << 30,
            },
            &mut |_, _| Ok(()),
        )
        .expect("prepare")
    });
    let mut m = base.clone();
    assert_eq!(m.treelets.len(), 1);
    while m.treelets.len() < treelets {
        m.treelets.push(m.treelets[0].clone());
    }
    m
}

fn plan(treelets: usize, workers: u32) -> JobPlan {
    JobPlan {
        name: String::new(),
        token: "token".into(),
        store_url: "mem://scene".into(),
        manifest: manifest(treelets),
        manifest_hash: "0".into(),
        shards: vec!["redis://127.0.0.1:1".into()],
        workers,
        bag_bytes: 1 << 16,
        codec: "none".into(),
        profile: None,
        cost: CostModel::default(),
        heartbeat: Duration::from_millis(100),
        dead_after: Duration::from_secs(1),
        in_hand: 256,
        stall_after: Duration::from_secs(60),
        worker_memory: None,
        adopt: true,
        replicate_root: false,
        durable: false,
        plan_only: false,
        chunks: None,
    }
}

/// Pixels and samples a ray or sample bag carries.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Tile {
    x0: u32,
    y0: u32,
    w: u32,
    h: u32,
    s0: u32,
    s1: u32,
}

impl Tile {
    fn paths(&self) -> u64 {
        (self.w * self.h * (self.s1 - self.s0)) as u64
    }
}

/// What a produced bag carries (the simulated shards).
#[derive(Clone, Copy, Debug)]
enum Payload {
    Rays(Tile),
    Samples(Tile),
}

/// A message a worker received, in order.
#[derive(Clone, Debug, PartialEq)]
enum Msg {
    Reconfigure {
        job_id: u64,
        services: Vec<String>,
        phase: String,
    },
    Bag(u64),
    Commit(u64),
    Stop(String),
    Refused(String),
}

/// A simulated worker process.
struct Wk {
    rx: UnboundedReceiver<Result<Assignment, Status>>,
    log: Vec<Msg>,
    job: Option<Job>,
    hand: Vec<Bag>,
    commits: u32,
    /// For each commit asked and not made, the bags in hand delivered before it: the
    /// worker processes its stream in order, so those first.
    commit_after: Vec<usize>,
    /// Sums and counts of the samples it accumulated this phase.
    film: Option<(PixelBuffer, Vec<u32>)>,
    accumulated: Vec<u64>,
    stats: WorkerStats,
    gone: bool,
}

/// An acknowledgement before it is sent, with what the worker keeps if it is accepted.
struct Prepared {
    req: AckRequest,
    samples: Vec<Tile>,
    accum_new: Vec<u64>,
}

/// Each pixel's test radiance (small integers: sums stay exact).
fn value(idx: usize) -> f32 {
    (idx % 7 + 1) as f32
}

struct Sim {
    s: State,
    wk: BTreeMap<u32, Wk>,
    payloads: HashMap<u64, Payload>,
    next_bag: u64,
    registered: u32,
    /// The shards' film parts.
    parts: Parts,
    commits: u32,
    /// Assemblies wait until released (the watchdog is slow).
    hold: bool,
}

use crate::assemble::tests::Parts;

/// Rows per film band in the tests: the 24 rows make five bands, the last a short one.
const BAND_ROWS: u32 = 5;

impl Sim {
    fn new(plan: JobPlan) -> Sim {
        let metrics = Arc::new(Metrics::new()).scope(&[]);
        Sim {
            s: State::new(plan, metrics),
            wk: BTreeMap::new(),
            payloads: HashMap::new(),
            next_bag: 1,
            registered: 0,
            parts: Parts::default(),
            commits: 0,
            hold: false,
        }
    }

    /// Register a worker (fixed services: as a Kubernetes pod) without opening its stream.
    fn register(&mut self, fixed: &[Service]) -> u32 {
        let n = self.registered;
        self.registered += 1;
        self.s
            .register(format!("w{n}"), 1000 + n, String::new(), fixed.to_vec())
    }

    fn open(&mut self, id: u32) {
        let (tx, rx) = unbounded_channel();
        self.wk.insert(
            id,
            Wk {
                rx,
                log: Vec::new(),
                job: None,
                hand: Vec::new(),
                commits: 0,
                commit_after: Vec::new(),
                film: None,
                accumulated: Vec::new(),
                stats: WorkerStats::default(),
                gone: false,
            },
        );
        self.s.stream_opened(id, tx);
        self.deliver_all();
    }

    fn join(&mut self) -> u32 {
        self.join_fixed(&[])
    }

    fn join_fixed(&mut self, fixed: &[Service]) -> u32 {
        let id = self.register(fixed);
        self.open(id);
        id
    }

    /// Read what worker `id` was sent.
    fn deliver(&mut self, id: u32) {
        let Some(w) = self.wk.get_mut(&id) else {
            return;
        };
        if w.gone {
            return;
        }
        while let Ok(m) = w.rx.try_recv() {
            let a = match m {
                Ok(a) => a,
                Err(e) => {
                    w.log.push(Msg::Refused(e.message().to_string()));
                    continue;
                }
            };
            match a.kind {
                Some(assignment::Kind::Reconfigure(job)) => {
                    w.log.push(Msg::Reconfigure {
                        job_id: job.job_id,
                        services: job.services.clone(),
                        phase: job.phase.clone(),
                    });
                    if w.job.as_ref().is_none_or(|j| j.job_id != job.job_id) {
                        // A new phase starts afresh; the same one keeps the film.
                        w.film = None;
                        w.accumulated.clear();
                        w.stats = WorkerStats::default();
                        w.hand.clear();
                        w.commits = 0;
                        w.commit_after.clear();
                    }
                    if w.film.is_none() && job.services.iter().any(|s| s == "accum") {
                        let n = (job.width * job.height) as usize;
                        w.film = Some((
                            PixelBuffer::new(glam::UVec2::new(job.width, job.height)),
                            vec![0; n],
                        ));
                    }
                    w.job = Some(job);
                }
                Some(assignment::Kind::Bag(b)) => {
                    w.log.push(Msg::Bag(b.id));
                    w.hand.push(b);
                }
                Some(assignment::Kind::CommitFilm(c)) => {
                    w.log.push(Msg::Commit(c.job_id));
                    w.commits += 1;
                    w.commit_after.push(w.hand.len());
                }
                Some(assignment::Kind::Stop(s)) => w.log.push(Msg::Stop(s.reason)),
                None => {}
            }
        }
    }

    fn deliver_all(&mut self) {
        let ids: Vec<u32> = self.wk.keys().copied().collect();
        for id in ids {
            self.deliver(id);
        }
    }

    fn w(&self, id: u32) -> &Wk {
        &self.wk[&id]
    }

    fn services_of(&self, id: u32) -> Vec<String> {
        self.w(id)
            .job
            .as_ref()
            .map(|j| j.services.clone())
            .unwrap_or_default()
    }

    /// Live simulated workers whose latest configuration hosts `service`.
    fn hosts(&self, service: &str) -> Vec<u32> {
        self.wk
            .iter()
            .filter(|(_, w)| !w.gone)
            .filter(|(id, _)| self.services_of(**id).iter().any(|s| s == service))
            .map(|(&id, _)| id)
            .collect()
    }

    fn hand(&self, id: u32) -> Vec<u64> {
        self.w(id).hand.iter().map(|b| b.id).collect()
    }

    /// Bags received so far (every `Bag` message), in order.
    fn received(&self, id: u32) -> Vec<u64> {
        self.w(id)
            .log
            .iter()
            .filter_map(|m| match m {
                Msg::Bag(b) => Some(*b),
                _ => None,
            })
            .collect()
    }

    fn new_bag(&mut self, p: Payload, service: &str) -> WireMeta {
        let id = self.next_bag;
        self.next_bag += 1;
        self.payloads.insert(id, p);
        let t = match p {
            Payload::Rays(t) | Payload::Samples(t) => t,
        };
        WireMeta {
            id,
            service: service.into(),
            records: t.w * t.h,
            rays: t.w * t.h,
            raw_bytes: 64 * (t.w * t.h) as u64,
            bytes: 32 * (t.w * t.h) as u64,
        }
    }

    /// The sample bags of a finished tile: its samples in two halves.
    fn samples(&mut self, t: Tile, out: &mut Vec<WireMeta>) {
        let mid = (t.s0 + t.s1).div_ceil(2);
        for (s0, s1) in [(t.s0, mid), (mid, t.s1)] {
            if s1 > s0 {
                out.push(self.new_bag(Payload::Samples(Tile { s0, s1, ..t }), "accum"));
            }
        }
    }

    /// Process `bags` (in worker `id`'s hand) as the real worker does, without sending.
    fn prepare(&mut self, id: u32, bags: &[u64]) -> Prepared {
        let job = self.w(id).job.clone().expect("configured");
        // With two treelets camera paths continue in trace[1] and finish there.
        let two = self.s.plan.manifest.treelets.len() > 1;
        let mut req = AckRequest {
            worker_id: id,
            job_id: job.job_id,
            bags: bags.to_vec(),
            ..Default::default()
        };
        let mut samples = Vec::new();
        let mut accum_new = Vec::new();
        for &b in bags {
            let Some(bag) = self.w(id).hand.iter().find(|x| x.id == b).cloned() else {
                continue;
            };
            let mut produced = Vec::new();
            if bag.service == "accum" {
                if self.w(id).accumulated.contains(&b) || accum_new.contains(&b) {
                    continue; // redelivered: already in the film
                }
                let Some(Payload::Samples(t)) = self.payloads.get(&b).copied() else {
                    panic!("bag {b} sent to accum carries no samples");
                };
                samples.push(t);
                accum_new.push(b);
            } else if !bag.inline.is_empty() {
                let (_, records) = open_bag(&bag.inline, b, job.width).expect("camera bag");
                for r in records {
                    let Record::Camera(c) = r else {
                        panic!("camera bag {b} holds {r:?}")
                    };
                    let t = Tile {
                        x0: c.x0,
                        y0: c.y0,
                        w: c.w,
                        h: c.h,
                        s0: c.s0,
                        s1: c.s1,
                    };
                    req.paths_generated += t.paths();
                    if two {
                        produced.push(self.new_bag(Payload::Rays(t), "trace[1]"));
                    } else {
                        req.paths_finished += t.paths();
                        self.samples(t, &mut produced);
                    }
                }
            } else {
                let Some(Payload::Rays(t)) = self.payloads.get(&b).copied() else {
                    panic!("bag {b} for {} carries no rays", bag.service);
                };
                req.paths_finished += t.paths();
                self.samples(t, &mut produced);
            }
            req.produced.extend(produced);
        }
        Prepared {
            req,
            samples,
            accum_new,
        }
    }

    /// What the worker keeps once the acknowledgement is accepted.
    fn keep(&mut self, id: u32, p: &Prepared) {
        let w = self.wk.get_mut(&id).expect("worker");
        w.hand.retain(|b| !p.req.bags.contains(&b.id));
        w.accumulated.extend(&p.accum_new);
        w.stats.bags_in += p.req.bags.len() as u64;
        w.stats.paths_generated += p.req.paths_generated;
        w.stats.paths_finished += p.req.paths_finished;
        w.stats.bags_out += p.req.produced.len() as u64;
        w.stats.bytes_out += p.req.produced.iter().map(|m| m.bytes).sum::<u64>();
        // Profiling measures tracing as the expensive part.
        for s in w.job.iter().flat_map(|j| j.services.iter()) {
            let work = w.stats.work.entry(s.clone()).or_insert(ServiceWork {
                requests: 0,
                compute_seconds: 0.0,
                bytes: 0,
            });
            work.requests += p.req.bags.len() as u64;
            work.compute_seconds += if s == "accum" { 1e-6 } else { 1e-3 };
        }
        if p.samples.is_empty() {
            return;
        }
        let width = w.job.as_ref().map_or(0, |j| j.width);
        let (film, counts) = w.film.as_mut().expect("an Accum worker has a film");
        for t in &p.samples {
            let n = t.s1 - t.s0;
            for y in t.y0..t.y0 + t.h {
                for x in t.x0..t.x0 + t.w {
                    let idx = (y * width + x) as usize;
                    counts[idx] += n;
                    let px = glam::UVec2::new(x, y);
                    film.add_weight(px, n as f64);
                    film.add_weighted(px, glam::Vec3::splat(n as f32 * value(idx)));
                    w.stats.film_samples += n as u64;
                }
            }
        }
    }

    /// Process and acknowledge `bags`; true if accepted.
    fn ack(&mut self, id: u32, bags: &[u64]) -> bool {
        let p = self.prepare(id, bags);
        let ok = self.s.ack(p.req.clone());
        if ok {
            self.keep(id, &p);
        }
        ok
    }

    /// Acknowledge everything in hand.
    fn ack_all(&mut self, id: u32) -> bool {
        let bags = self.hand(id);
        self.ack(id, &bags)
    }

    fn report_of(&self, id: u32) -> WorkerReport {
        let w = self.w(id);
        WorkerReport {
            id,
            services: w
                .job
                .as_ref()
                .map(|j| j.services.clone())
                .unwrap_or_default(),
            treelets: Vec::new(),
            resident_bytes: 0,
            load_seconds: 0.0,
            cpu_seconds: 0.0,
            stats: w.stats.clone(),
            peak_rss_bytes: 0,
            kept_treelets: 0,
        }
    }

    /// Report, with the film if it hosts Accum (what the worker does on CommitFilm).
    fn commit(&mut self, id: u32) {
        let report = self.report_of(id);
        let w = self.wk.get_mut(&id).expect("worker");
        w.commits = w.commits.saturating_sub(1);
        if !w.commit_after.is_empty() {
            w.commit_after.remove(0);
        }
        let bags = w.accumulated.len();
        let job_id = w.job.as_ref().map_or(0, |j| j.job_id);
        let film = self.film_ref(id, bags);
        self.s.report(id, job_id, report, film);
        self.assemble();
    }

    /// The worker's film as a commit covering `bags` sample bags: its bands written to the
    /// shards, as the worker writes them.
    fn film_ref(&mut self, id: u32, bags: usize) -> Option<FilmRef> {
        let (film, counts) = self.wk[&id].film.clone()?;
        self.commits += 1;
        let mut parts = Vec::new();
        for (i, rows) in bands(film.size.y, BAND_ROWS).enumerate() {
            let bytes = encode_band(&film, &counts, rows.clone());
            let part = FilmPart {
                shard: i as u32 % 2,
                key: format!("film:{id}:{}:{i}", self.commits),
                hash: xxhash_rust::xxh3::xxh3_64(&bytes),
                y0: rows.start,
                rows: rows.end - rows.start,
            };
            self.parts.0.insert((part.shard, part.key.clone()), bytes);
            parts.push(part);
        }
        Some(FilmRef { parts, bags })
    }

    /// What the server's watchdog does: read films into an image (the finished render's,
    /// or a preview's), and delete the parts no assembly will read.
    fn assemble(&mut self) {
        if self.hold {
            return;
        }
        if let Some(a) = self.s.take_assembly() {
            let rt = tokio::runtime::Builder::new_current_thread()
                .build()
                .expect("runtime");
            let r = rt.block_on(a.run(&self.parts));
            self.s.assembled(r);
        }
        for part in self.s.take_garbage() {
            self.parts.0.remove(&part);
        }
    }

    /// Let held assemblies run.
    fn release(&mut self) {
        self.hold = false;
        self.assemble();
    }

    /// Declared dead by the watchdog.
    fn kill(&mut self, id: u32) {
        self.wk.get_mut(&id).expect("worker").gone = true;
        self.s.remove(id, "declared dead: test", false);
        self.assemble();
    }

    /// SIGTERM: commit, then leave.
    fn leave(&mut self, id: u32) {
        self.commit(id);
        self.wk.get_mut(&id).expect("worker").gone = true;
        self.s.remove(id, "left (SIGTERM)", true);
        self.assemble();
    }

    /// One worker does one thing (acknowledges its hand, or commits); false if none can.
    fn step(&mut self) -> bool {
        self.deliver_all();
        if matches!(self.s.stage, Stage::Succeeded | Stage::Failed(_)) {
            return false;
        }
        let ids: Vec<u32> = self.wk.keys().copied().collect();
        for id in ids {
            let (gone, holds, commits, before) = {
                let w = self.w(id);
                let before = w.commit_after.first().copied().unwrap_or(w.hand.len());
                (w.gone, !w.hand.is_empty(), w.commits > 0, before)
            };
            if gone {
                continue;
            }
            // In stream order: the bags before a commit, the commit, then the rest.
            if holds && (!commits || before > 0) {
                let n = if commits { before } else { usize::MAX };
                let bags: Vec<u64> = self.hand(id).into_iter().take(n).collect();
                assert!(self.ack(id, &bags), "worker {id}'s ack of {bags:?} refused");
                let w = self.wk.get_mut(&id).expect("worker");
                for m in &mut w.commit_after {
                    *m = m.saturating_sub(bags.len());
                }
                return true;
            }
            if commits {
                self.commit(id);
                return true;
            }
        }
        false
    }

    /// Step until `done` holds (or nothing moves).
    fn run_until(&mut self, done: impl Fn(&Sim) -> bool) {
        for _ in 0..100_000 {
            self.deliver_all();
            if done(self) || !self.step() {
                self.deliver_all();
                return;
            }
        }
        panic!("the job does not settle");
    }

    fn run(&mut self) {
        self.run_until(|_| false);
    }

    fn phase(&self) -> String {
        self.s.progress().phase
    }

    /// Run to the end; the job must have succeeded.
    fn finish(&mut self) -> JobResult {
        self.run();
        assert_eq!(
            self.s.stage,
            Stage::Succeeded,
            "events: {:#?}",
            self.s.events
        );
        let r = self.s.take_result().expect("a result");
        let left: Vec<_> = self.parts.0.keys().collect();
        assert!(left.is_empty(), "film parts left on the shards: {left:?}");
        for (id, w) in &self.wk {
            if !w.gone {
                assert_eq!(
                    w.log.last(),
                    Some(&Msg::Stop("the job succeeded".into())),
                    "worker {id}"
                );
            }
        }
        r
    }
}

/// Every pixel counted exactly `SPP` samples and resolves to its test radiance.
fn assert_film(r: &JobResult) {
    assert_eq!(r.sample_counts.len(), (W * H) as usize);
    for (i, &c) in r.sample_counts.iter().enumerate() {
        assert_eq!(c, SPP, "pixel {i} counted {c} samples");
    }
    assert_eq!((r.image.width, r.image.height), (W, H));
    let ratio = manifest(1).film.imaging_ratio;
    for (i, px) in r.image.rgb.chunks(3).enumerate() {
        assert!((px[0] - ratio * value(i)).abs() < 1e-4, "pixel {i}: {px:?}");
    }
}

fn bag_ids(log: &[Msg]) -> BTreeSet<u64> {
    log.iter()
        .filter_map(|m| match m {
            Msg::Bag(b) => Some(*b),
            _ => None,
        })
        .collect()
}

const CAMERA: u64 = 1 << 63;

// ---- Registration and assignment ----

#[test]
fn the_job_starts_when_every_worker_opened_its_stream() {
    let mut sim = Sim::new(plan(1, 2));
    let a = sim.register(&[]);
    let b = sim.register(&[]);
    sim.open(a);
    assert_eq!(sim.phase(), "waiting");
    assert!(sim.w(a).log.is_empty(), "nothing before the job starts");
    assert_eq!(sim.s.job_id(), 0);
    sim.open(b);
    sim.deliver_all();
    let p = sim.s.progress();
    assert_eq!(p.phase, "rendering");
    assert_eq!((p.paths_done, p.paths_total, p.workers), (0, PATHS, 2));
    let job = sim.s.job_id();
    assert!(job != 0);
    // Each gets its services first, then the trace host every camera tile (inline).
    for (id, services) in [(a, "trace[0]"), (b, "accum")] {
        assert_eq!(
            sim.w(id).log[0],
            Msg::Reconfigure {
                job_id: job,
                services: vec![services.into()],
                phase: "render".into()
            }
        );
    }
    let cams: Vec<u64> = (0..TILES as u64).map(|n| CAMERA | n).collect();
    assert_eq!(sim.received(a), cams);
    assert!(sim.w(a).hand.iter().all(|b| !b.inline.is_empty()));
    assert!(sim.received(b).is_empty(), "no camera work for accum");
    assert_eq!(sim.s.pids_hosting("accum"), vec![1001]);
}

#[test]
fn in_hand_limits_the_bags_sent_and_acks_release_more() {
    let mut p = plan(1, 2);
    p.in_hand = 2;
    let mut sim = Sim::new(p);
    let t = sim.join();
    let _a = sim.join();
    assert_eq!(sim.hand(t), vec![CAMERA, CAMERA | 1]);
    assert!(sim.ack(t, &[CAMERA]));
    sim.deliver_all();
    assert_eq!(sim.hand(t), vec![CAMERA | 1, CAMERA | 2]);
}

#[test]
fn an_undisturbed_job_profiles_renders_and_counts_every_sample_once() {
    let mut p = plan(1, 3);
    p.profile = Some(ProfilePass::new(24, 2));
    let mut sim = Sim::new(p);
    let ids = [sim.join(), sim.join(), sim.join()];
    assert_eq!(sim.phase(), "profiling");
    let profile_job = sim.s.job_id();
    // Profiling: one worker per service, 24×14 at 1 spp.
    assert_eq!(sim.s.progress().paths_total, 24 * 14);
    match &sim.w(ids[0]).log[0] {
        Msg::Reconfigure { phase, .. } => assert_eq!(phase, "profile"),
        m => panic!("{m:?}"),
    }
    sim.run_until(|s| s.phase() == "rendering");
    let render_job = sim.s.job_id();
    assert_ne!(render_job, profile_job);
    // Every worker committed the profiling phase once before the render started.
    for id in ids {
        let commits: Vec<&Msg> = sim
            .w(id)
            .log
            .iter()
            .filter(|m| matches!(m, Msg::Commit(_)))
            .collect();
        assert_eq!(commits, vec![&Msg::Commit(profile_job)], "worker {id}");
    }
    // Profiling measured tracing as the work: it gets two of the three workers.
    // (Accum's share is small: trace[0] is replicated on every worker, one of them
    // hosting Accum too, rather than Accum keeping a worker to itself.)
    let a = sim.s.allocation().expect("the render allocation");
    assert!(a.hosts(Service::Trace(0)).len() >= 2, "{}", a.summary());
    assert_eq!(a.hosts(Service::Accum).len(), 1, "{}", a.summary());
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.render.deaths, 0);
    assert_eq!(r.render.run.paths, PATHS);
    assert_eq!(r.render.run.film_samples, PATHS);
    assert_eq!(r.render.run.workers.len(), 3, "every worker reported");
    let (profile, loads) = r.profile.as_ref().expect("profiling ran");
    assert_eq!(profile.run.paths, 24 * 14);
    assert!(!loads.is_empty());
    let st = &r.render.run.orchestrator.total;
    assert_eq!(st.bags_submitted, st.bags_processed, "{st:?}");
    assert_eq!(st.bags_failed, 0);
    assert_eq!(sim.s.progress().phase, "succeeded");
    assert!(sim.s.take_result().is_none(), "the result is taken once");
    // A worker showing up now is told the job is over.
    let late = sim.join();
    assert_eq!(sim.w(late).log, vec![Msg::Stop("the job is over".into())]);
}

#[test]
fn with_the_root_replicated_every_worker_holds_it_and_the_job_completes() {
    let mut p = plan(3, 2);
    p.profile = Some(ProfilePass::new(24, 2));
    p.replicate_root = true;
    let mut sim = Sim::new(p);
    let ids = [sim.join(), sim.join()];
    sim.run_until(|s| s.phase() == "rendering");
    let a = sim.s.allocation().expect("the render allocation");
    assert_eq!(a.hosts(Service::Trace(0)).len(), 2, "{}", a.summary());
    for id in ids {
        assert!(
            sim.services_of(id).contains(&"trace[0]".to_string()),
            "worker {id}: {:?}",
            sim.services_of(id)
        );
    }
    // The other services are shared out, none lost.
    for s in [Service::Trace(1), Service::Trace(2), Service::Accum] {
        assert!(!a.hosts(s).is_empty(), "{s} in {}", a.summary());
    }
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.render.deaths, 0);
    assert_eq!(r.render.run.film_samples, PATHS);
}

#[test]
fn a_plan_only_job_ends_after_profiling_with_its_forecast_and_renders_nothing() {
    let mut p = plan(3, 2);
    p.profile = Some(ProfilePass::new(24, 2));
    p.replicate_root = true;
    p.plan_only = true;
    let mut sim = Sim::new(p);
    let ids = [sim.join(), sim.join()];
    assert_eq!(sim.phase(), "profiling");
    let profile_job = sim.s.job_id();
    sim.run();
    assert_eq!(sim.s.stage, Stage::Succeeded, "{:#?}", sim.s.events);
    assert_eq!(sim.phase(), "planned");
    assert!(
        sim.s.allocation().is_none(),
        "no render phase was allocated"
    );
    assert!(sim.s.take_result().is_none(), "no image");
    let plan = sim.s.forecast().expect("the forecast");
    assert_eq!(plan.paths, PATHS);
    assert_eq!(plan.depth, 3, "the scene's depth");
    assert_eq!(plan.profile.depth, 2, "the profiling pass's");
    assert_eq!(plan.profile.paths, 24 * 14);
    let a = &plan.asked;
    assert_eq!(a.workers, 2);
    assert_eq!(a.allocation.workers.len(), 2, "{}", a.allocation_summary);
    for s in [
        Service::Trace(0),
        Service::Trace(1),
        Service::Trace(2),
        Service::Accum,
    ] {
        assert!(
            !a.allocation.hosts(s).is_empty(),
            "{s} in {}",
            a.allocation_summary
        );
    }
    // The simulated workers measured 1 ms a trace bag: the render is scaled from it.
    assert!(a.render_seconds > 0.0 && a.cpu_hours > 0.0, "{a:?}");
    assert!(a.traffic_from_trial, "measured on the trial");
    assert_eq!(a.worker_memory_bytes.len(), 2);
    let f = &plan.fastest_at_same_cost;
    assert!(f.cpu_hours <= a.cpu_hours * (1.0 + 1e-9), "{f:?}");
    assert!(f.render_seconds <= a.render_seconds, "{f:?}");
    // Every worker took part in profiling and the trial only, committed both, and was
    // stopped.
    for id in ids {
        let log = &sim.w(id).log;
        let phases: Vec<(&str, u64)> = log
            .iter()
            .filter_map(|m| match m {
                Msg::Reconfigure { phase, job_id, .. } => Some((phase.as_str(), *job_id)),
                _ => None,
            })
            .collect();
        assert_eq!(phases.len(), 2, "worker {id}: {phases:?}");
        assert_eq!(phases[0], ("profile", profile_job), "worker {id}");
        assert_eq!(phases[1].0, "trial", "worker {id}");
        assert!(log.contains(&Msg::Commit(profile_job)), "worker {id}");
        assert!(log.contains(&Msg::Commit(phases[1].1)), "worker {id}");
        assert_eq!(
            log.last(),
            Some(&Msg::Stop("the job was a plan: nothing is rendered".into())),
            "worker {id}"
        );
    }
    assert!(
        sim.s
            .events
            .iter()
            .any(|e| e.starts_with("planned: 2 workers")),
        "{:#?}",
        sim.s.events
    );
    // The trial ran the render's allocation (on the profile's paths at the render's
    // samples per pixel).
    assert!(
        sim.s
            .events
            .iter()
            .any(|e| e.starts_with("trial phase: 2 workers")),
        "{:#?}",
        sim.s.events
    );
}

/// A render in chunks as short as they come (10⁻¹² s asked for) within `time_limit`:
/// samples 0..1 (a first chunk is one sample), 1..3 (twice the last, until two sizes
/// tell a chunk's overhead from its samples' time), then one at a time.
fn chunked(time_limit: Option<Duration>) -> JobPlan {
    let mut p = plan(2, 2);
    p.chunks = Some(crate::plan::ChunkPlan {
        time_limit,
        noise: None,
        chunk_seconds: 1e-12,
    });
    p
}

/// Camera bag ids the workers of `sim` received, in order.
fn cameras_received(sim: &Sim) -> Vec<u64> {
    sim.wk
        .values()
        .flat_map(|w| bag_ids(&w.log))
        .filter(|id| id >> 63 == 1)
        .collect()
}

#[test]
fn a_render_in_chunks_previews_between_them_and_ends_with_every_sample() {
    let mut sim = Sim::new(chunked(None));
    let ids = [sim.join(), sim.join()];
    assert_eq!(sim.phase(), "rendering");
    let job = sim.s.job_id();
    // Each chunk's camera bags go out once the last one's work is done, behind its
    // commit round.
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.spp, SPP);
    assert_eq!(
        r.stopped,
        Some(rayfarm_render::progressive::Stopped::Samples)
    );
    assert_eq!(r.render.run.spp, SPP);
    assert_eq!(r.render.run.film_samples, PATHS, "every sample once");
    // Three chunks (0..1, 1..3, 3..4) of six camera bags, no id twice.
    let cams = cameras_received(&sim);
    assert_eq!(cams.len(), 3 * TILES, "{cams:?}");
    assert_eq!(cams.iter().collect::<BTreeSet<_>>().len(), cams.len());
    // A preview after each chunk but the last, with the samples so far.
    let pv = sim.s.preview().expect("previews");
    assert_eq!((pv.seq, pv.spp), (2, 3));
    assert_eq!((pv.image.width, pv.image.height), (W, H));
    let ratio = manifest(1).film.imaging_ratio;
    for (i, px) in pv.image.rgb.chunks(3).enumerate() {
        assert!((px[0] - ratio * value(i)).abs() < 1e-4, "pixel {i}: {px:?}");
    }
    // Every worker committed after each chunk, in the one render phase.
    for id in ids {
        let commits = sim
            .w(id)
            .log
            .iter()
            .filter(|m| **m == Msg::Commit(job))
            .count();
        assert_eq!(commits, 3, "worker {id}");
    }
    let previews = sim
        .s
        .events
        .iter()
        .filter(|e| e.starts_with("preview "))
        .count();
    assert_eq!(previews, 2, "{:#?}", sim.s.events);
}

/// The sample a chunk's camera bag starts at (see `camera_bags_for`).
fn chunk_of(camera: u64) -> u64 {
    (camera & !(1 << 63)) >> 24
}

#[test]
fn the_next_chunk_renders_while_the_films_of_the_last_are_assembled() {
    let mut sim = Sim::new(chunked(None));
    sim.join();
    sim.join();
    let job = sim.s.job_id();
    // The watchdog is slow: no preview is assembled until released.
    sim.hold = true;
    sim.run();
    // The first chunk (0..1) was committed and the second (1..3) rendered meanwhile;
    // the third waits for the preview.
    assert!(sim.s.preview().is_none());
    assert_eq!(sim.s.progress().paths_done, (W * H * 3) as u64);
    let cams = cameras_received(&sim);
    assert_eq!(cams.len(), 2 * TILES, "{cams:?}");
    // On every stream the commit round comes before any camera bag of the second chunk.
    for w in sim.wk.values() {
        let commit = w.log.iter().position(|m| *m == Msg::Commit(job));
        let second = w
            .log
            .iter()
            .position(|m| matches!(m, Msg::Bag(b) if b >> 63 == 1 && chunk_of(*b) == 1));
        if let Some(second) = second {
            assert!(commit.is_some_and(|c| c < second), "{:?}", w.log);
        }
    }
    sim.release();
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.spp, SPP);
    assert_eq!(r.render.run.film_samples, PATHS, "every sample once");
    let pv = sim.s.preview().expect("previews");
    assert_eq!((pv.seq, pv.spp), (2, 3));
}

/// [`chunked`] on three workers and one treelet: one of them hosts Accum alone.
fn chunked_on_three() -> JobPlan {
    let mut p = plan(1, 3);
    p.chunks = chunked(None).chunks;
    p
}

#[test]
fn an_accum_worker_leaving_between_chunks_keeps_its_film_in_the_image() {
    let mut sim = Sim::new(chunked_on_three());
    for _ in 0..3 {
        sim.join();
    }
    sim.run_until(|s| s.s.preview().is_some());
    // SIGTERM: its film of every sample it accumulated stays (a preview read it, and
    // the image reads it again); another worker takes Accum over.
    let a = sim.hosts("accum")[0];
    sim.leave(a);
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.spp, SPP);
    assert_eq!(r.render.deaths, 0);
}

#[test]
fn an_accum_death_in_a_commit_round_behind_the_next_chunk_skips_that_preview() {
    let mut sim = Sim::new(chunked_on_three());
    for _ in 0..3 {
        sim.join();
    }
    // The first chunk's commit round is out, the second chunk behind it.
    sim.run_until(|s| cameras_received(s).len() > TILES);
    let a = sim.hosts("accum")[0];
    sim.kill(a);
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.spp, SPP);
    assert!(
        r.events
            .iter()
            .any(|e| e == "no preview at 1 samples a pixel: a worker left before committing"),
        "{:#?}",
        r.events
    );
    // The previews after it hold every sample so far, the dead worker's replayed.
    let pv = sim.s.preview().expect("a later preview");
    assert_eq!(pv.spp, 3);
}

#[test]
fn a_time_limit_ends_a_render_in_chunks_with_the_samples_reached() {
    // No time at all: the first chunk (a sample a pixel) is always rendered, then the
    // render stops.
    let mut sim = Sim::new(chunked(Some(Duration::ZERO)));
    sim.join();
    sim.join();
    let r = sim.finish();
    assert_eq!(r.spp, 1);
    assert_eq!(
        r.stopped,
        Some(rayfarm_render::progressive::Stopped::TimeLimit)
    );
    assert!(
        r.sample_counts.iter().all(|&c| c == 1),
        "every pixel one sample"
    );
    let ratio = manifest(1).film.imaging_ratio;
    for (i, px) in r.image.rgb.chunks(3).enumerate() {
        assert!((px[0] - ratio * value(i)).abs() < 1e-4, "pixel {i}: {px:?}");
    }
    assert_eq!(r.render.run.film_samples, (W * H) as u64);
    assert!(sim.s.preview().is_none(), "no chunk before the last");
    assert_eq!(cameras_received(&sim).len(), TILES);
    assert!(
        sim.s
            .events
            .iter()
            .any(|e| e.contains("render stopped at 1 samples a pixel (TimeLimit")),
        "{:#?}",
        sim.s.events
    );
}

#[test]
fn a_noise_target_ends_a_render_in_chunks_once_the_batch_means_reach_it() {
    // Every sample of a pixel has the same value: once two chunks tell the noise (the
    // first is one sample), it is 0, at or below any target.
    let mut p = chunked(None);
    if let Some(c) = p.chunks.as_mut() {
        c.noise = Some(0.01);
    }
    let mut sim = Sim::new(p);
    sim.join();
    sim.join();
    let r = sim.finish();
    assert_eq!(r.stopped, Some(rayfarm_render::progressive::Stopped::Noise));
    assert_eq!(r.spp, 2);
    assert_eq!(r.error, Some(0.0));
    assert!(
        r.sample_counts.iter().all(|&c| c == 2),
        "every pixel two samples"
    );
    let ratio = manifest(1).film.imaging_ratio;
    for (i, px) in r.image.rgb.chunks(3).enumerate() {
        assert!((px[0] - ratio * value(i)).abs() < 1e-4, "pixel {i}: {px:?}");
    }
    // The first chunk's image was the one preview; the second's is the result.
    assert_eq!(sim.s.preview().map(|p| (p.seq, p.spp)), Some((1, 1)));
}

#[test]
fn a_render_in_chunks_continues_from_its_journal_with_the_chunk_it_recorded() {
    let (mut a, mut rx) = journaled(chunked(None), 1, None);
    for _ in 0..3 {
        a.join();
    }
    // Into the second chunk (its camera bags out, the commit round of the first ahead of
    // them): its snapshot records it.
    a.run_until(|s| cameras_received(s).len() > TILES);
    a.deliver_all();
    let mut records = Vec::new();
    drain(&mut rx, &mut records);
    let last = records
        .iter()
        .rev()
        .find_map(|r| match r {
            Entry::Snapshot(s) => Some(s.clone()),
            _ => None,
        })
        .expect("a snapshot");
    assert_eq!((last.chunk_start, last.chunk_end), (1, 3), "{last:?}");
    assert!(last.render_seconds >= 0.0);
    // A second orchestrator takes it from there: the chunk in the system, then the rest.
    let (b, r) = resume_from(&a, &records, chunked(None));
    assert_film(&r);
    assert_eq!(r.spp, SPP);
    let cams = cameras_received(&b);
    // The camera bags of chunk 1..3, still in the system (from the journal, their bytes
    // made again), then those of chunk 3..4.
    assert_eq!(cams.len(), 2 * TILES, "{cams:?}");
}

#[test]
fn camera_bags_are_dealt_to_every_root_host_in_turn() {
    // No profiling: the render phase starts with the camera bags of all tiles queued;
    // a film of 10×6 tiles has more than the workers' inboxes hold.
    let mut p = plan(1, 2);
    p.replicate_root = true;
    p.manifest.film.bounds.max = glam::UVec2::new(160, 96);
    let tiles = 10 * 6;
    let mut sim = Sim::new(p);
    let ids = [sim.join(), sim.join()];
    assert_eq!(sim.phase(), "rendering");
    let got: Vec<usize> = ids
        .iter()
        .map(|&id| {
            sim.received(id)
                .iter()
                .filter(|&&b| b & CAMERA != 0)
                .count()
        })
        .collect();
    assert_eq!(got.iter().sum::<usize>(), tiles, "{got:?}");
    // Dealt one by one, not all to whoever was served first.
    assert!(got[0].abs_diff(got[1]) <= 1, "{got:?}");
}

#[test]
fn progress_counts_finished_paths_of_accepted_acks() {
    let mut sim = Sim::new(plan(2, 3));
    let (t0, t1, _a) = (sim.join(), sim.join(), sim.join());
    assert_eq!(sim.services_of(t1), vec!["trace[1]".to_string()]);
    // Camera tiles start paths; they finish in trace[1].
    assert!(sim.ack(t0, &[CAMERA, CAMERA | 1]));
    assert_eq!(sim.s.progress().paths_done, 0);
    sim.deliver_all();
    assert_eq!(
        sim.hand(t1).len(),
        2,
        "the two tiles' rays went to trace[1]"
    );
    let first = sim.hand(t1)[0];
    assert!(sim.ack(t1, &[first]));
    assert_eq!(sim.s.progress().paths_done, 16 * 16 * SPP as u64);
    let r = sim.finish();
    assert_film(&r);
}

// ---- The acknowledgement ledger ----

#[test]
fn a_duplicate_ack_is_refused_and_counts_nothing() {
    let mut sim = Sim::new(plan(1, 2));
    let (t, a) = (sim.join(), sim.join());
    let p = sim.prepare(t, &[CAMERA]);
    assert!(sim.s.ack(p.req.clone()));
    sim.keep(t, &p);
    let done = sim.s.progress().paths_done;
    assert!(!sim.s.ack(p.req.clone()), "the same ack again");
    assert_eq!(sim.s.progress().paths_done, done);
    sim.deliver_all();
    // The first ack's two sample bags reached Accum once; the duplicate added none.
    assert_eq!(sim.received(a).len(), 2);
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(
        r.render.run.orchestrator.total.bags_processed,
        (TILES * 3) as u64
    );
}

#[test]
fn an_ack_for_a_bag_not_in_hand_is_refused_whole() {
    let mut p = plan(1, 3);
    p.in_hand = 2;
    let mut sim = Sim::new(p);
    let (t1, t2, _a) = (sim.join(), sim.join(), sim.join());
    let h1 = sim.hand(t1);
    let h2 = sim.hand(t2);
    assert_eq!((h1.len(), h2.len()), (2, 2));
    // A bag of the other worker, one still queued, one that never existed, one already
    // acknowledged: each spoils the whole request.
    let mut p = sim.prepare(t1, &h1);
    for stray in [h2[0], CAMERA | 5, 77_777] {
        p.req.bags = vec![h1[0], stray];
        assert!(!sim.s.ack(p.req.clone()), "with {stray:x}");
    }
    assert!(sim.ack(t1, &[h1[0]]));
    assert!(!sim.s.ack(AckRequest {
        worker_id: t1,
        job_id: sim.s.job_id(),
        bags: vec![h1[0]],
        paths_generated: 5,
        paths_finished: 5,
        ..Default::default()
    }));
    assert_eq!(sim.s.progress().paths_done, 16 * 16 * SPP as u64);
    // Unknown worker.
    assert!(!sim.s.ack(AckRequest {
        worker_id: 99,
        job_id: sim.s.job_id(),
        bags: vec![h2[0]],
        ..Default::default()
    }));
    // Nothing was lost: the refused bags are still in hand and the job completes.
    assert!(sim.hand(t1).contains(&h1[1]));
    let r = sim.finish();
    assert_film(&r);
}

#[test]
fn an_ack_listing_a_bag_twice_is_refused() {
    let mut sim = Sim::new(plan(1, 2));
    let (t, a) = (sim.join(), sim.join());
    assert!(sim.ack(t, &[CAMERA]));
    sim.deliver_all();
    let s = sim.hand(a)[0];
    let mut p = sim.prepare(a, &[s]);
    p.req.bags = vec![s, s];
    let accepted = sim.s.ack(p.req.clone());
    if accepted {
        sim.keep(a, &p);
    }
    // Had it counted twice, no film could cover Accum's ledger and the phase would
    // never end.
    sim.run();
    assert_eq!(sim.s.stage, Stage::Succeeded, "{:?}", sim.s.progress());
    assert!(!accepted, "a bag is held once");
    assert_film(&sim.s.take_result().expect("result"));
}

#[test]
fn an_ack_with_the_previous_phase_job_id_is_refused() {
    let mut p = plan(1, 2);
    p.profile = Some(ProfilePass::new(16, 2));
    let mut sim = Sim::new(p);
    let (t, _a) = (sim.join(), sim.join());
    let old = sim.s.job_id();
    sim.run_until(|s| s.phase() == "rendering");
    // The render phase's camera bags have the ids the profiling ones had.
    assert!(sim.hand(t).contains(&CAMERA));
    let mut p = sim.prepare(t, &[CAMERA]);
    p.req.job_id = old;
    assert!(!sim.s.ack(p.req));
    let r = sim.finish();
    assert_film(&r);
}

#[test]
fn an_error_ack_fails_the_job_and_stops_every_worker() {
    let mut sim = Sim::new(plan(1, 2));
    let (t, a) = (sim.join(), sim.join());
    let mut p = sim.prepare(t, &[CAMERA]);
    p.req.error = "corrupt payload".into();
    assert!(sim.s.ack(p.req), "the report of a failure is accepted");
    let Stage::Failed(msg) = &sim.s.stage else {
        panic!("{:?}", sim.s.stage)
    };
    assert!(msg.contains("corrupt payload"), "{msg}");
    assert_eq!(sim.s.progress().error.as_deref(), Some(msg.as_str()));
    sim.deliver_all();
    for id in [t, a] {
        assert_eq!(
            sim.w(id).log.last(),
            Some(&Msg::Stop("the job failed".into()))
        );
    }
    assert!(sim.s.take_result().is_none());
}

#[test]
fn a_produced_bag_with_an_id_in_use_fails_the_job() {
    let mut sim = Sim::new(plan(1, 2));
    let (t, _a) = (sim.join(), sim.join());
    let mut p = sim.prepare(t, &[CAMERA]);
    // Reuses the id of a camera bag still in hand.
    p.req.produced[0].id = CAMERA | 3;
    assert!(sim.s.ack(p.req));
    let Stage::Failed(msg) = &sim.s.stage else {
        panic!("{:?}", sim.s.stage)
    };
    assert!(msg.contains("already in the system"), "{msg}");
}

#[test]
fn a_produced_bag_for_an_unknown_service_fails_the_job() {
    let mut sim = Sim::new(plan(1, 2));
    let (t, _a) = (sim.join(), sim.join());
    let mut p = sim.prepare(t, &[CAMERA]);
    p.req.produced[0].service = "trace[9".into();
    assert!(sim.s.ack(p.req));
    assert!(
        matches!(&sim.s.stage, Stage::Failed(m) if m.contains("unknown service")),
        "{:?}",
        sim.s.stage
    );
}

#[test]
fn a_job_that_goes_quiet_with_unfinished_paths_fails() {
    let mut sim = Sim::new(plan(1, 2));
    let (t, _a) = (sim.join(), sim.join());
    let h = sim.hand(t);
    assert!(sim.ack(t, &h[..5]));
    // The last tile claims one path more than it finished.
    let mut p = sim.prepare(t, &h[5..]);
    p.req.paths_generated += 1;
    assert!(sim.s.ack(p.req.clone()));
    sim.keep(t, &p);
    sim.run();
    assert!(
        matches!(&sim.s.stage, Stage::Failed(m) if m.contains("went quiet")),
        "{:?}",
        sim.s.stage
    );
}

#[test]
fn an_unregistered_worker_is_refused_its_stream() {
    let mut sim = Sim::new(plan(1, 2));
    let (tx, mut rx) = unbounded_channel();
    sim.s.stream_opened(42, tx);
    let e = rx.try_recv().expect("a reply").expect_err("refused");
    assert_eq!(e.code(), tonic::Code::NotFound);
}

// ---- Deaths ----

#[test]
fn a_dead_workers_bags_go_to_the_survivor_and_its_late_ack_is_refused() {
    let mut sim = Sim::new(plan(1, 3));
    let (t1, t2, a) = (sim.join(), sim.join(), sim.join());
    assert_eq!(sim.hosts("trace[0]"), vec![t1, t2]);
    let h1 = sim.hand(t1);
    assert_eq!(h1.len(), 3, "the tiles are split between the trace hosts");
    // t1 acknowledges one tile, then is declared dead holding two; the ack it was
    // writing when it died arrives after.
    assert!(sim.ack(t1, &[h1[0]]));
    let late = sim.prepare(t1, &h1[1..]);
    let before = sim.received(t2).len();
    sim.kill(t1);
    sim.deliver_all();
    assert_eq!(
        sim.received(t2)[before..],
        h1[1..],
        "exactly t1's bags, in order"
    );
    assert!(!sim.s.ack(late.req.clone()), "a dead worker's ack");
    assert_eq!(sim.s.progress().deaths, 1);
    assert_eq!(sim.s.progress().workers, 2);
    assert!(sim.s.events.iter().any(|e| e.contains("declared dead")));
    // One departure, naming the worker, for the operator's Events.
    assert_eq!(sim.s.departures.len(), 1);
    let d = &sim.s.departures[0];
    assert!(d.dead);
    assert_eq!(d.worker, "w0", "t1 registered first");
    assert!(
        d.what.contains("declared dead") && d.what.contains("trace[0]"),
        "{}",
        d.what
    );
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.render.deaths, 1);
    // t1's tile was acknowledged once; its sample bags stayed with Accum.
    assert_eq!(sim.received(a).len(), 2 * TILES);
    assert_eq!(r.render.run.workers.len(), 2, "the survivors reported");
}

#[test]
fn adoption_gives_an_orphaned_service_to_the_least_busy_worker() {
    // trace[0], trace[1], accum, and a second trace[0].
    let mut sim = Sim::new(plan(2, 4));
    let ids = [sim.join(), sim.join(), sim.join(), sim.join()];
    let t1 = sim.hosts("trace[1]")[0];
    sim.run_until(|s| !s.hand(t1).is_empty());
    let held = sim.hand(t1);
    let job = sim.s.job_id();
    sim.kill(t1);
    sim.deliver_all();
    // The lowest id with the fewest services takes trace[1]: reconfigured for the same
    // job, then sent the dead worker's bags.
    let heir = *ids.iter().find(|&&i| i != t1).expect("a survivor");
    let log = &sim.w(heir).log;
    let at = log
        .iter()
        .rposition(|m| matches!(m, Msg::Reconfigure { .. }))
        .expect("reconfigured");
    let Msg::Reconfigure {
        job_id, services, ..
    } = &log[at]
    else {
        unreachable!()
    };
    assert_eq!(*job_id, job);
    assert!(services.contains(&"trace[1]".to_string()), "{services:?}");
    assert_eq!(services.len(), 2);
    assert_eq!(bag_ids(&log[at..]), held.iter().copied().collect());
    assert!(
        sim.s
            .events
            .iter()
            .any(|e| e == &format!("worker {heir} takes over trace[1]"))
    );
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.render.deaths, 1);
}

#[test]
fn without_adoption_a_replacement_takes_the_vacancy_and_the_waiting_bags() {
    let mut p = plan(2, 3);
    p.adopt = false;
    let mut sim = Sim::new(p);
    let _ids = [sim.join(), sim.join(), sim.join()];
    let t1 = sim.hosts("trace[1]")[0];
    sim.run_until(|s| s.hand(t1).len() >= 2);
    let held: BTreeSet<u64> = sim.hand(t1).into_iter().collect();
    sim.kill(t1);
    sim.run();
    // Nobody hosts trace[1]: its bags wait, nothing is committed.
    assert_eq!(sim.phase(), "rendering");
    assert!(
        sim.wk
            .values()
            .all(|w| !w.log.iter().any(|m| matches!(m, Msg::Commit(_))))
    );
    let new = sim.join();
    assert_eq!(sim.services_of(new), vec!["trace[1]".to_string()]);
    assert!(held.is_subset(&bag_ids(&sim.w(new).log)));
    let r = sim.finish();
    assert_film(&r);
}

#[test]
fn a_worker_joining_the_render_phase_hosts_its_fixed_services() {
    // Workers started for their services (RAYFARM_SERVICES), then more once profiling allocated.
    let mut p = plan(2, 5);
    p.adopt = false;
    p.profile = Some(ProfilePass::new(16, 2));
    let mut sim = Sim::new(p);
    for s in [Service::Trace(0), Service::Trace(1), Service::Accum] {
        sim.join_fixed(&[s]);
    }
    assert_eq!(sim.phase(), "profiling");
    sim.run_until(|s| s.phase() == "rendering");
    let extra = sim.join_fixed(&[Service::Trace(1)]);
    assert_eq!(sim.services_of(extra), vec!["trace[1]".to_string()]);
    // Two die; the replacement started for trace[1] must not take the Accum vacancy.
    let (t1, acc) = (sim.hosts("trace[1]")[0], sim.hosts("accum")[0]);
    sim.kill(t1);
    sim.kill(acc);
    let r1 = sim.join_fixed(&[Service::Trace(1)]);
    assert_eq!(sim.services_of(r1), vec!["trace[1]".to_string()]);
    let r2 = sim.join_fixed(&[Service::Accum]);
    assert_eq!(sim.services_of(r2), vec!["accum".to_string()]);
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.render.deaths, 2);
}

#[test]
fn workers_joining_a_running_phase_count_in_its_statistics_once() {
    // Kubernetes: the render phase starts with the pods there are (one trace[0], one
    // Accum) while the allocation asks for three trace[0]; the Deployment is scaled and
    // two more trace[0] pods register mid-phase, take camera tiles, and commit with the
    // others. The phase's statistics are the sum of every worker's report.
    let mut p = plan(1, 4);
    p.adopt = false;
    p.in_hand = 1;
    p.profile = Some(ProfilePass::new(24, 2));
    // 80×48: fifteen camera tiles, enough to be left for the late pods.
    let (w, h) = (2 * W, 2 * H);
    let ov = rayfarm_render::builder::Overrides {
        resolution: Some(glam::UVec2::new(w, h)),
        ..Default::default()
    };
    apply_overrides(&mut p.manifest, &ov);
    let mut sim = Sim::new(p);
    let t0 = sim.join_fixed(&[Service::Trace(0)]);
    let a = sim.join_fixed(&[Service::Accum]);
    assert_eq!(sim.phase(), "profiling");
    sim.run_until(|s| s.phase() == "rendering");
    let phases: Vec<&String> = sim
        .s
        .events
        .iter()
        .filter(|e| e.contains(" phase: "))
        .collect();
    assert_eq!(
        phases,
        [
            "profiling phase: 2 workers, trace[0]×2 accum×2",
            "render phase: 2 workers, trace[0]×3 accum×1"
        ]
    );
    // t0 traces a tile before the others are there.
    assert!(sim.ack_all(t0));
    let t1 = sim.join_fixed(&[Service::Trace(0)]);
    let t2 = sim.join_fixed(&[Service::Trace(0)]);
    assert_eq!(sim.hosts("trace[0]"), vec![t0, t1, t2]);
    // Both take tiles of their own before anyone commits.
    assert!(!sim.hand(t1).is_empty() && !sim.hand(t2).is_empty());
    assert!(sim.ack_all(t1));
    assert!(sim.ack_all(t2));
    let r = sim.finish();
    let paths = (w * h * SPP) as u64;
    assert_eq!(r.sample_counts.len(), (w * h) as usize);
    assert!(r.sample_counts.iter().all(|&c| c == SPP));
    let reports: Vec<WorkerReport> = [t0, a, t1, t2].iter().map(|&i| sim.report_of(i)).collect();
    for id in [t0, t1, t2] {
        assert!(
            sim.report_of(id).stats.paths_generated > 0,
            "worker {id} traced camera tiles"
        );
    }
    let sum = |f: fn(&WorkerReport) -> u64| reports.iter().map(f).sum::<u64>();
    let run = &r.render.run;
    let mut ids: Vec<u32> = run.workers.iter().map(|w| w.id).collect();
    ids.sort();
    assert_eq!(ids, vec![t0, a, t1, t2], "each worker's report once");
    assert_eq!(run.paths, sum(|w| w.stats.paths_generated));
    assert_eq!(run.paths, paths);
    assert_eq!(run.film_samples, paths);
    assert_eq!(run.bytes_compressed, sum(|w| w.stats.bytes_out));
    assert!(run.bytes_compressed > 0);
    assert_eq!(run.bags, sum(|w| w.stats.bags_out));
    // Its seconds are the phase's wall time, the figure the operator logs.
    let done = format!("render done in {:.2}s", run.seconds);
    assert!(r.events.contains(&done), "{done}: {:?}", r.events);
}

// ---- Accum deaths and film commits ----

#[test]
fn an_accum_death_drops_its_film_and_replays_its_sample_bags() {
    let mut sim = Sim::new(plan(1, 3));
    let (t1, t2, a) = (sim.join(), sim.join(), sim.join());
    // Half the tiles are traced and accumulated.
    let h = sim.hand(t1);
    assert!(sim.ack(t1, &h));
    sim.deliver_all();
    assert!(sim.ack_all(a));
    let accumulated: BTreeSet<u64> = sim.w(a).accumulated.iter().copied().collect();
    assert_eq!(accumulated.len(), TILES, "two sample bags per tile of t1");
    assert_eq!(sim.s.accumulated(a), TILES);
    sim.kill(a);
    sim.deliver_all();
    assert!(
        sim.s
            .events
            .iter()
            .any(|e| e == &format!("{TILES} sample bags of worker {a} queued again"))
    );
    // t1 adopts Accum (fewest services, lowest id) and is sent the samples again.
    let log = &sim.w(t1).log;
    let at = log
        .iter()
        .rposition(|m| matches!(m, Msg::Reconfigure { .. }))
        .expect("reconfigured");
    assert!(
        matches!(&log[at], Msg::Reconfigure { services, .. } if services == &["trace[0]", "accum"])
    );
    assert_eq!(bag_ids(&log[at..]), accumulated);
    let _ = t2;
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.render.deaths, 1);
}

#[test]
fn replayed_sample_bags_wait_for_a_new_accum_host_before_the_commit() {
    let mut p = plan(1, 2);
    p.adopt = false;
    let mut sim = Sim::new(p);
    let (t, a) = (sim.join(), sim.join());
    sim.run_until(|s| s.hand(t).is_empty() && s.hand(a).is_empty());
    assert_eq!(sim.s.accumulated(a), 2 * TILES);
    // Everything is done and Accum is asked for its film, but dies before reporting.
    assert!(matches!(sim.w(a).log.last(), Some(Msg::Commit(_))));
    sim.commit(t);
    sim.kill(a);
    sim.run();
    assert_eq!(
        sim.phase(),
        "rendering",
        "its samples are lost until replayed"
    );
    let new = sim.join_fixed(&[Service::Accum]);
    assert_eq!(sim.services_of(new), vec!["accum".to_string()]);
    assert_eq!(sim.hand(new).len(), 2 * TILES);
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.render.deaths, 1);
    // A new commit round went to both.
    let commits = |id: u32| {
        sim.w(id)
            .log
            .iter()
            .filter(|m| matches!(m, Msg::Commit(_)))
            .count()
    };
    assert_eq!((commits(t), commits(new)), (2, 1));
}

#[test]
fn the_phase_ends_only_when_every_film_covers_its_samples() {
    let mut sim = Sim::new(plan(1, 2));
    let (t, a) = (sim.join(), sim.join());
    sim.run_until(|s| s.w(a).commits > 0 && s.w(t).commits > 0);
    let job = sim.s.job_id();
    assert_eq!(sim.w(t).log.last(), Some(&Msg::Commit(job)));
    sim.commit(t);
    // A film covering fewer bags than Accum acknowledged, and a report of another job,
    // do not end the phase.
    let report = sim.report_of(a);
    let f = sim.film_ref(a, TILES);
    sim.s.report(a, job, report.clone(), f);
    assert_eq!(sim.phase(), "rendering");
    let f = sim.film_ref(a, 2 * TILES);
    sim.s.report(a, job ^ 2, report, f);
    assert_eq!(sim.phase(), "rendering");
    sim.commit(a);
    assert_eq!(sim.phase(), "succeeded");
    let r = sim.s.take_result().expect("result");
    assert_film(&r);
    assert!(r.events.iter().any(|e| e.starts_with("render done")));
}

#[test]
fn a_clean_leave_keeps_a_complete_film_and_is_no_death() {
    let mut sim = Sim::new(plan(1, 3));
    let (t1, _t2, a) = (sim.join(), sim.join(), sim.join());
    let h = sim.hand(t1);
    assert!(sim.ack(t1, &h));
    sim.deliver_all();
    assert!(sim.ack_all(a));
    // SIGTERM: it commits a film of all it accumulated, then leaves; t1 adopts Accum and
    // gets none of those bags again.
    let before = sim.received(t1).len();
    sim.leave(a);
    sim.deliver_all();
    assert!(sim.received(t1)[before..].is_empty());
    assert!(sim.services_of(t1).contains(&"accum".to_string()));
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.render.deaths, 0);
    assert_eq!(sim.s.progress().deaths, 0);
    assert!(r.events.iter().any(|e| e.contains("left (SIGTERM)")));
}

#[test]
fn a_clean_leave_with_a_stale_film_replays_its_samples() {
    let mut sim = Sim::new(plan(1, 3));
    let (t1, t2, a) = (sim.join(), sim.join(), sim.join());
    let h = sim.hand(t1);
    assert!(sim.ack(t1, &h));
    sim.deliver_all();
    assert!(sim.ack_all(a));
    // A film of the first half, then more samples, then a leave without a new film.
    sim.commit(a);
    let h = sim.hand(t2);
    assert!(sim.ack(t2, &h));
    sim.deliver_all();
    assert!(sim.ack_all(a));
    sim.wk.get_mut(&a).expect("a").gone = true;
    sim.s.remove(a, "left (SIGTERM)", true);
    assert!(
        sim.s
            .events
            .iter()
            .any(|e| e == &format!("{} sample bags of worker {a} queued again", 2 * TILES))
    );
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.render.deaths, 0);
}

#[test]
fn a_commit_racing_an_accum_death_commits_again_without_the_dead_film() {
    let mut sim = Sim::new(plan(1, 3));
    let (t1, t2, a) = (sim.join(), sim.join(), sim.join());
    sim.run_until(|s| s.w(a).commits > 0);
    // Accum reports its film; before the others do, it dies.
    sim.commit(a);
    sim.commit(t1);
    sim.kill(a);
    assert_eq!(sim.phase(), "rendering");
    sim.deliver_all();
    assert_eq!(
        sim.hand(t1).len(),
        2 * TILES,
        "t1 adopted Accum and replays it all"
    );
    // t2's report of the first round arrives late; it does not end the phase.
    sim.commit(t2);
    assert_eq!(sim.phase(), "rendering");
    let r = sim.finish();
    assert_film(&r);
    let commits: Vec<usize> = [t1, t2]
        .iter()
        .map(|&id| {
            sim.w(id)
                .log
                .iter()
                .filter(|m| matches!(m, Msg::Commit(_)))
                .count()
        })
        .collect();
    assert_eq!(commits, vec![2, 2]);
}

#[test]
fn a_commit_racing_a_trace_death_completes_with_the_survivors() {
    let mut sim = Sim::new(plan(1, 3));
    let (t1, t2, a) = (sim.join(), sim.join(), sim.join());
    sim.run_until(|s| s.w(a).commits > 0);
    sim.commit(a);
    sim.commit(t1);
    assert_eq!(sim.phase(), "rendering");
    // t2 dies holding nothing, before reporting.
    sim.kill(t2);
    assert_eq!(sim.phase(), "succeeded");
    let r = sim.s.take_result().expect("result");
    assert_film(&r);
    assert_eq!(r.render.deaths, 1);
    assert_eq!(r.render.run.workers.len(), 2);
}

#[test]
fn a_replacement_joining_during_a_commit_round_is_asked_to_commit() {
    let mut p = plan(1, 3);
    p.adopt = false;
    let mut sim = Sim::new(p);
    let (t1, t2, a) = (sim.join(), sim.join(), sim.join());
    sim.run_until(|s| s.w(a).commits > 0);
    sim.commit(a);
    // t2 dies before reporting; its replacement (its Deployment restarted it) arrives
    // while t1 has not reported yet.
    sim.kill(t2);
    let new = sim.join();
    assert_eq!(sim.services_of(new), vec!["trace[0]".to_string()]);
    sim.commit(t1);
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.render.deaths, 1);
    assert_eq!(
        r.render.run.workers.len(),
        3,
        "the replacement reported too"
    );
}

// ---- The profiling → render switch ----

#[test]
fn a_death_right_after_the_switch_to_render_requeues_its_render_bags() {
    let mut p = plan(1, 3);
    p.profile = Some(ProfilePass::new(24, 2));
    let mut sim = Sim::new(p);
    let _ids = [sim.join(), sim.join(), sim.join()];
    sim.run_until(|s| s.phase() == "rendering");
    let traces = sim.hosts("trace[0]");
    assert!(traces.len() >= 2, "{traces:?}");
    let (dead, heirs) = (traces[0], traces[1..].to_vec());
    let held = sim.hand(dead);
    assert!(!held.is_empty());
    let before: Vec<usize> = heirs.iter().map(|&h| sim.received(h).len()).collect();
    // It dies before acknowledging anything of the render phase.
    sim.kill(dead);
    sim.deliver_all();
    let redone: BTreeSet<_> = heirs
        .iter()
        .zip(&before)
        .flat_map(|(&h, &b)| sim.received(h)[b..].to_vec())
        .collect();
    assert_eq!(redone, held.iter().copied().collect());
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.render.deaths, 1);
    assert_eq!(r.profile.as_ref().map(|p| p.0.deaths), Some(0));
    assert_eq!(sim.s.progress().deaths, 1);
}

#[test]
fn a_death_between_the_profile_commit_and_its_report() {
    let mut p = plan(1, 3);
    p.profile = Some(ProfilePass::new(24, 2));
    let mut sim = Sim::new(p);
    let ids = [sim.join(), sim.join(), sim.join()];
    sim.run_until(|s| ids.iter().all(|&i| s.w(i).commits > 0));
    // Two report; the trace host dies before it does.
    let t = sim.hosts("trace[0]")[0];
    for &i in &ids {
        if i != t {
            sim.commit(i);
        }
    }
    assert_eq!(sim.phase(), "profiling");
    sim.kill(t);
    // The phase ends with the survivors, and the render allocation is over them.
    assert_eq!(sim.phase(), "rendering");
    let a = sim.s.allocation().expect("allocation");
    assert_eq!(a.workers.len(), 2);
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.profile.as_ref().map(|p| p.0.deaths), Some(1));
    assert_eq!(r.render.deaths, 0);
}

#[test]
fn an_accum_death_during_profiling_replays_before_the_switch() {
    let mut p = plan(1, 3);
    p.profile = Some(ProfilePass::new(24, 2));
    let mut sim = Sim::new(p);
    let _ids = [sim.join(), sim.join(), sim.join()];
    let a = sim.hosts("accum")[0];
    sim.run_until(|s| s.w(a).accumulated.len() >= 2);
    let profile_job = sim.s.job_id();
    sim.kill(a);
    sim.run_until(|s| s.phase() == "rendering");
    // The profiling phase ended with the replayed samples in the heir's film.
    let heir = sim
        .wk
        .iter()
        .find(|(_, w)| {
            !w.gone
                && w.log.iter().any(|m| {
                    matches!(m, Msg::Reconfigure { job_id, services, .. }
                        if *job_id == profile_job && services.contains(&"accum".to_string()) && services.len() == 2)
                })
        })
        .map(|(&id, _)| id);
    assert!(heir.is_some(), "someone adopted Accum during profiling");
    let r = sim.finish();
    assert_film(&r);
    assert_eq!(r.profile.as_ref().map(|p| p.0.deaths), Some(1));
}

// ---- The journal: an orchestrator started again continues the render phase ----

/// A job keeping its journal; the records it wrote, in order, are read from the channel.
fn journaled(
    plan: JobPlan,
    epoch: u64,
    resume: Option<Resume>,
) -> (Sim, UnboundedReceiver<(u64, Entry)>) {
    let mut sim = Sim::new(plan);
    let (outbox, rx) = crate::journal::Outbox::channel();
    sim.s.set_journal(outbox, epoch, resume);
    (sim, rx)
}

fn drain(rx: &mut UnboundedReceiver<(u64, Entry)>, into: &mut Vec<Entry>) {
    while let Ok((seq, r)) = rx.try_recv() {
        assert_eq!(
            seq as usize,
            into.len() + 1,
            "records are numbered in order"
        );
        into.push(r);
    }
}

/// A second orchestrator resumes from the first `cut` records of the first one's journal
/// (a prefix: what the shard held when the first one died), with new workers and the
/// bags still on the shards; its result.
fn resume_from(first: &Sim, records: &[Entry], plan: JobPlan) -> (Sim, JobResult) {
    let resume = Resume::replay(records).expect("a snapshot first");
    let (mut sim, _rx) = journaled(plan, 2, Some(resume));
    // The shards still hold every payload; new bag ids start after the old ones (the
    // epoch's worker ids do that for real workers).
    sim.payloads = first.payloads.clone();
    sim.next_bag = first.next_bag;
    assert!(sim.s.resuming());
    let ids = [sim.join(), sim.join(), sim.join()];
    assert!(ids.iter().all(|&id| id > 1 << EPOCH_SHIFT), "{ids:?}");
    assert_eq!(sim.phase(), "rendering", "no profiling again");
    let r = sim.finish();
    (sim, r)
}

#[test]
fn an_orchestrator_started_again_continues_the_render_from_any_prefix_of_its_journal() {
    let mut p = plan(2, 3);
    p.profile = Some(ProfilePass::new(24, 2));
    let (mut a, mut rx) = journaled(p.clone(), 1, None);
    for _ in 0..3 {
        a.join();
    }
    a.run_until(|s| s.phase() == "rendering");
    let mut records = Vec::new();
    drain(&mut rx, &mut records);
    assert!(
        matches!(records.as_slice(), [Entry::Snapshot(_)]),
        "profiling is not journaled; the render phase starts with a snapshot: {records:?}"
    );
    let render_job = a.s.job_id();
    // Part of the render: bags acknowledged (some sample bags accumulated), a snapshot
    // in the middle, more acknowledgements, bags left in hand.
    for i in 0..6 {
        if i == 3 {
            a.s.snapshot();
        }
        if !a.step() {
            break;
        }
    }
    drain(&mut rx, &mut records);
    assert!(a.phase() == "rendering", "the job is not over yet");
    assert!(a.wk.values().any(|w| !w.hand.is_empty()), "bags in flight");
    let acks = records
        .iter()
        .filter(|r| matches!(r, Entry::Ack(_)))
        .count();
    assert!(acks >= 3, "{acks} acknowledgements journaled");
    let snapshots = records.len() - acks;
    assert_eq!(snapshots, 2, "the first and the one taken in the middle");
    let alloc = a.s.allocation().expect("allocation").workers;
    // Every prefix that holds the first snapshot resumes to the same film, every
    // sample counted once.
    for cut in 1..=records.len() {
        let (b, r) = resume_from(&a, &records[..cut], p.clone());
        assert_film(&r);
        assert_eq!(b.s.job_id(), 0, "the phase ended");
        assert!(r.profile.is_none(), "cut {cut}: no profiling phase");
        assert_eq!(
            r.allocation.workers, alloc,
            "cut {cut}: the journaled allocation"
        );
        assert!(
            b.wk.values()
                .all(|w| w.log.iter().all(
                    |m| !matches!(m, Msg::Reconfigure { job_id, .. } if *job_id != render_job)
                )),
            "cut {cut}: the resumed phase keeps the job id its bags are stored under"
        );
    }
}

#[test]
fn a_journal_resumes_as_written_and_sample_bags_stay_in_it() {
    let (mut a, mut rx) = journaled(plan(1, 2), 1, None);
    a.join();
    a.join();
    let mut records = Vec::new();
    // Run the whole render; the last state of the journal has every camera and ray
    // bag consumed and every sample bag still there.
    a.run_until(|s| s.s.progress().paths_done == PATHS);
    drain(&mut rx, &mut records);
    let r = Resume::replay(&records).expect("journal");
    let bags = r.bags();
    assert!(!bags.is_empty());
    assert!(bags.iter().all(|b| b.service == "accum"), "{bags:?}");
    assert_eq!(bags.len(), 2 * TILES, "two sample bags per tile");
    assert_eq!(r.paths(), (PATHS, PATHS));
    // A snapshot taken now says the same.
    a.s.snapshot();
    drain(&mut rx, &mut records);
    let s = Resume::replay(&records).expect("journal");
    assert!(s.acks.is_empty());
    assert_eq!(s.bags(), bags);
    assert_eq!(s.paths(), r.paths());
    // Rebuilding the film from those sample bags alone gives the whole image.
    let (_, done) = resume_from(&a, &records, plan(1, 2));
    assert_film(&done);
}

#[test]
fn a_film_counting_a_sample_twice_fails_the_job_instead_of_being_output() {
    let mut sim = Sim::new(plan(1, 2));
    let (_, a) = (sim.join(), sim.join());
    sim.run_until(|s| s.w(a).commits > 0 || s.wk.values().any(|w| w.commits > 0));
    for w in sim.wk.values_mut() {
        if let Some((_, counts)) = w.film.as_mut() {
            counts[5] += 1;
        }
    }
    sim.run();
    match &sim.s.stage {
        Stage::Failed(m) => assert!(
            m.contains("pixel (5, 0)") && m.contains(&format!("{} samples, not {SPP}", SPP + 1)),
            "{m}"
        ),
        st => panic!("{st:?}"),
    }
}
