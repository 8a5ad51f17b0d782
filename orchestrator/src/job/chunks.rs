//! A render phase in chunks of samples ([`JobPlan::chunks`]): the camera bags of one
//! chunk at a time. When a chunk's work is done the schedule (the single process's,
//! [`PassSchedule`]) says what next. Where its answer does not depend on the image (no
//! noise target, or within a noise pass), the next chunk goes out at once, with a commit
//! round ahead of it on every worker's stream: an Accum worker commits its film before
//! it takes a sample of the next chunk, so the commit is exactly the chunks so far, and
//! the films are assembled into the preview while the workers render on. At the end of
//! a noise pass the phase waits for the image: the commit round and the assembly run
//! first, and the chunks' batch means (each chunk's pixel means the difference of two
//! assembled images weighted by their filter weights) say whether to stop. Either way a
//! render of `S` samples a pixel equals the one-shot render at `spp = S`, and the same
//! budget stops the single process and the orchestrator at the same samples.
//!
//! Workers keep their films between chunks (each commit covers every sample bag of the
//! phase so far), so faults are handled as in a one-batch phase: an Accum worker's death
//! replays its sample bags (a preview whose commit round it was in is skipped), and a
//! render continued from its journal continues the chunk in the system.

use super::*;
use crate::plan::ChunkPlan;
use rayfarm_render::progressive::{BatchNoise, Budget, PassSchedule, Stopped};
use rayfarm_render::spectrum::luminance;
use std::ops::Range;

/// The noise estimate of a render in chunks, from the images its chunks end with.
struct ChunkNoise {
    noise: BatchNoise,
    /// Per pixel, at the last chunk's end: Σw·Y (Y the resolved luminance) and Σw.
    last: Vec<(f64, f64)>,
    /// Samples a pixel `last` holds.
    spp: u32,
    /// The next image only sets `last`: a render continued from its journal, whose first
    /// image holds the chunks before the restart too.
    baseline: bool,
}

impl ChunkNoise {
    fn new(pixels: usize, baseline: bool) -> ChunkNoise {
        ChunkNoise {
            noise: BatchNoise::new(glam::UVec2::new(pixels as u32, 1)),
            last: vec![(0.0, 0.0); pixels],
            spp: 0,
            baseline,
        }
    }

    /// The image so far at `spp` samples a pixel, with its weights: the pixel means of
    /// the samples since the last image are what it gained over that one (a skipped
    /// preview makes one batch of two chunks).
    fn add(&mut self, a: &Assembled, spp: u32) {
        let n = spp.saturating_sub(std::mem::replace(&mut self.spp, spp));
        let means = a
            .image
            .rgb
            .chunks_exact(3)
            .zip(&a.weights)
            .zip(self.last.iter_mut())
            .map(|((rgb, &w), last)| {
                let y = luminance(glam::Vec3::new(rgb[0], rgb[1], rgb[2])) as f64;
                let now = (y * w as f64, w as f64);
                let (dy, dw) = (now.0 - last.0, now.1 - last.1);
                *last = now;
                (dw > 0.0).then(|| dy / dw)
            });
        if std::mem::take(&mut self.baseline) {
            means.for_each(drop);
        } else {
            self.noise.add_means(means, n);
        }
    }
}

/// Where a render in chunks stands.
pub(super) struct Chunks {
    sched: PassSchedule,
    /// The chunk in the system.
    current: Range<u32>,
    /// When it went out.
    t0: Instant,
    /// When the render phase started (earlier than this orchestrator when continued
    /// from a journal): what the time limit counts from.
    start: Instant,
    /// The noise estimate, with a noise target.
    noise: Option<ChunkNoise>,
    /// The schedule was told of the current chunk's end.
    work_done: bool,
    /// The commit round of a chunk before the one in the system, if not all in.
    round: Option<Round>,
    /// The chunk whose films are being assembled, and whether the schedule waits for the
    /// image to say what next.
    assembling: Option<(Range<u32>, bool)>,
    /// The schedule said stop: the phase ends.
    ended: bool,
}

/// A commit round that runs while the next chunk renders: every worker commits what it
/// holds of `samples` (the chunks so far) before any bag of the next chunk.
struct Round {
    samples: Range<u32>,
    /// The workers asked, and the sample bags each commit must cover.
    targets: Vec<(u32, usize)>,
    /// One of them left or died before committing: the preview is skipped.
    broken: bool,
}

impl Chunks {
    /// The schedule of a render phase of `spp` samples a pixel: from its start, or
    /// continued from a journal whose chunk in the system is `current`, `seconds` into
    /// the render.
    pub(super) fn new(
        plan: &ChunkPlan,
        spp: u32,
        pixels: usize,
        resumed: Option<(Range<u32>, f64)>,
    ) -> Chunks {
        let budget = Budget {
            time_limit: plan.time_limit,
            noise: plan.noise,
        };
        // Continued past its first chunk: the first image holds earlier chunks too.
        let continued = resumed.as_ref().is_some_and(|(c, _)| c.start > 0);
        let (mut sched, current, seconds) = match resumed {
            Some((current, seconds)) => (
                PassSchedule::resumed(spp, budget, plan.chunk_seconds, current.start),
                current,
                seconds,
            ),
            None => {
                let mut s = PassSchedule::new(spp, budget, plan.chunk_seconds);
                // The first chunk is never refused: a sample a pixel, its time unknown.
                let first = s.next(0.0, &mut |_| None).unwrap_or(0..spp);
                (s, first, 0.0)
            }
        };
        if current.is_empty() {
            sched.cancel();
        }

        let now = Instant::now();
        Chunks {
            sched,
            current,
            t0: now,
            start: now
                .checked_sub(std::time::Duration::from_secs_f64(seconds.max(0.0)))
                .unwrap_or(now),
            noise: plan.noise.map(|_| ChunkNoise::new(pixels, continued)),
            work_done: false,
            round: None,
            assembling: None,
            ended: false,
        }
    }

    /// The samples of the chunk in the system.
    pub(super) fn current(&self) -> Range<u32> {
        self.current.clone()
    }

    /// Seconds rendered since the render phase's start.
    pub(super) fn seconds(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Samples a pixel reached, why the render stopped and the last noise estimate, once
    /// the schedule said stop.
    pub(super) fn outcome(&self) -> (u32, Stopped, Option<f64>) {
        let s = self.sched.state();
        (s.spp, s.stopped, s.error)
    }
}

impl State {
    /// The work of the chunk in the system is done (every bag acknowledged). True when
    /// the chunk takes it from here: the next chunk went out with a commit round ahead
    /// of it, or the phase waits for the previous chunk's preview. False when the phase
    /// goes on as a one-batch phase does, with a commit round: the schedule said stop
    /// (the phase ends with the films), or it waits for this chunk's image
    /// ([`State::chunk_done`] then assembles it).
    pub(super) fn chunk_work_done(&mut self) -> bool {
        let Some(ch) = self.chunks.as_mut() else {
            return false;
        };
        if ch.ended {
            return false;
        }
        if !ch.work_done {
            ch.work_done = true;
            let seconds = ch.t0.elapsed().as_secs_f64();
            ch.sched.finished(ch.current.clone(), seconds);
            tracing::info!(samples = ?ch.current, seconds, "chunk rendered");
        }
        if ch.round.is_some() || self.previewing.is_some() || self.preview_pending {
            return true;
        }
        if ch.sched.needs_image() || self.phase.as_ref().is_none_or(|p| p.committing) {
            return false;
        }
        let seconds = ch.seconds();
        let done = ch.current.clone();
        let next = match ch.sched.next(seconds, &mut |_| None) {
            Ok(next) => next,
            Err(why) => {
                ch.ended = true;
                self.event(format!(
                    "render stopped at {} samples a pixel ({why:?}, {seconds:.1} s of rendering)",
                    done.end
                ));
                return false;
            }
        };
        // The commit round goes ahead of the next chunk's bags on every stream.
        let targets = self.commit_round();
        if let Some(ch) = self.chunks.as_mut() {
            ch.round = Some(Round {
                samples: done,
                targets,
                broken: false,
            });
        }
        self.start_chunk(next);
        true
    }

    /// A worker in a commit round that runs behind the next chunk left: the round's
    /// films no longer hold its samples, so that preview is skipped.
    pub(super) fn leaves_round(&mut self, id: u32) {
        if let Some(r) = self.chunks.as_mut().and_then(|c| c.round.as_mut())
            && r.targets.iter().any(|&(t, _)| t == id)
        {
            r.broken = true;
        }
    }

    /// Whether the commit round behind the chunk in the system is all in: its films then
    /// wait to be assembled into the preview.
    pub(super) fn check_round(&mut self) {
        let Some(r) = self.chunks.as_ref().and_then(|c| c.round.as_ref()) else {
            return;
        };
        if r.broken {
            let samples = r.samples.clone();
            if let Some(ch) = self.chunks.as_mut() {
                ch.round = None;
            }
            self.event(format!(
                "no preview at {} samples a pixel: a worker left before committing",
                samples.end
            ));
            return;
        }
        let all = r.targets.iter().all(|&(id, bags)| {
            self.conns.get(&id).is_some_and(|c| {
                c.reported && (bags == 0 || c.film.as_ref().is_some_and(|f| f.bags == bags))
            })
        });
        if !all {
            return;
        }
        let samples = r.samples.clone();
        if let Some(ch) = self.chunks.as_mut() {
            ch.round = None;
        }
        self.assemble_preview(samples, false);
    }

    /// The chunk in the system is done and every worker committed, the phase waiting for
    /// its image: assemble the films so far (true), or, once the schedule said stop, let
    /// the phase end (false).
    pub(super) fn chunk_done(&mut self) -> bool {
        if self.previewing.is_some() || self.preview_pending {
            return true;
        }
        let Some(ch) = self.chunks.as_ref() else {
            return false;
        };
        if ch.ended {
            return false;
        }
        let current = ch.current.clone();
        self.assemble_preview(current, true);
        true
    }

    /// The films so far, as the phase's end would read them (every pixel has the samples
    /// `samples.end`), wait to be assembled; `decides`: the schedule waits for the image.
    fn assemble_preview(&mut self, samples: Range<u32>, decides: bool) {
        let (Some(p), Some(ch)) = (self.phase.as_ref(), self.chunks.as_mut()) else {
            return;
        };
        let size = p.manifest.film.bounds.size();
        let mut films = p.retired.clone();
        films.extend(
            self.conns
                .values()
                .filter(|c| c.core.is_some())
                .filter_map(|c| c.film.as_ref().map(|f| f.parts.clone())),
        );
        self.previewing = Some(Assembly {
            size: (size.x, size.y),
            spp: samples.end,
            imaging_ratio: p.manifest.film.imaging_ratio,
            films,
            weights: ch.noise.is_some(),
        });
        ch.assembling = Some((samples, decides));
    }

    /// A chunk's films, if they wait to be assembled (the watchdog reads them).
    pub(super) fn take_preview_assembly(&mut self) -> Option<Assembly> {
        let a = self.previewing.take()?;
        self.preview_pending = true;
        Some(a)
    }

    /// A chunk's films assembled: the noise estimate takes the chunk and the image is the
    /// preview. Where the schedule waited for it, it says what next: another chunk, or
    /// the end of the phase with this image. A film that cannot be read fails the job,
    /// as at a phase's end.
    pub(super) fn preview_assembled(&mut self, r: Result<Assembled, AssembleError>) {
        self.preview_pending = false;
        if self.stage != Stage::Running {
            return;
        }
        let a = match r {
            Ok(a) => a,
            Err(e) => return self.fail(format!("assembling the films of a chunk: {e}")),
        };
        let Some(ch) = self.chunks.as_mut() else {
            return;
        };
        let Some((samples, decides)) = ch.assembling.take() else {
            return;
        };
        let spp = samples.end;
        if let Some(n) = ch.noise.as_mut() {
            n.add(&a, spp);
        }
        if !decides {
            self.show_preview(a, spp);
            // The chunk in the system may have waited for this preview.
            return self.check();
        }
        let seconds = ch.seconds();
        let Chunks {
            sched,
            noise,
            ended,
            ..
        } = ch;
        let next = sched.next(seconds, &mut |_| {
            noise.as_ref().and_then(|n| n.noise.error())
        });
        let next = match next {
            Ok(next) => next,
            Err(why) => {
                *ended = true;
                let error = sched.state().error;
                self.event(format!(
                    "render stopped at {spp} samples a pixel ({why:?}, {seconds:.1} s of rendering{})",
                    error.map_or(String::new(), |e| format!(", estimated error {e:.4}"))
                ));
                // The image is this one: the phase ends without reading the films again
                // (which are deleted once the job has its image).
                self.end_phase();
                if let Some(a) = self.finishing.as_mut().and_then(|f| f.assembly.take()) {
                    self.stale.extend(a.owned_keys());
                }
                return self.assembled(Ok(a));
            }
        };
        self.show_preview(a, spp);
        self.start_chunk(next);
    }

    /// `a`, of `spp` samples a pixel, is the latest preview.
    fn show_preview(&mut self, a: Assembled, spp: u32) {
        let seq = self.preview.as_ref().map_or(0, |p| p.seq) + 1;
        self.event(format!(
            "preview {seq} at {spp} samples a pixel ({}x{})",
            a.image.width, a.image.height
        ));
        self.preview = Some(Preview {
            spp,
            image: std::sync::Arc::new(a.image),
            seq,
        });
    }

    /// Send out the camera bags of samples `samples`.
    fn start_chunk(&mut self, samples: Range<u32>) {
        let (Some(p), Some(ch)) = (self.phase.as_mut(), self.chunks.as_mut()) else {
            return;
        };
        ch.current = samples.clone();
        ch.t0 = Instant::now();
        ch.work_done = false;
        p.committing = false;
        for b in camera_bags_for(&p.manifest, samples) {
            let m = BagMeta::from(&b);
            p.inline.insert(b.id, b.bytes);
            p.metas.insert(m.id, m.clone());
            if let Err(e) = p.orch.submit(None, m) {
                return self.fail(format!("camera work: {e}"));
            }
        }
        self.last_progress = Instant::now();
        self.snapshot();
        self.pump();
    }

    /// The latest preview of a render in chunks.
    pub fn preview(&self) -> Option<Preview> {
        self.preview.clone()
    }
}
