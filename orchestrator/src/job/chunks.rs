//! A render phase in chunks of samples ([`JobPlan::chunks`]): the camera bags of one
//! chunk at a time; when a chunk's work is done and the Accum workers committed, the
//! films so far are assembled, and then either the next chunk goes out (the image is the
//! preview) or, once the schedule says stop (every sample taken, the time limit, the
//! noise target), the phase ends with that image, of the samples reached. The noise is
//! the chunks' batch means, each chunk's pixel means the difference of two assembled
//! images weighted by their filter weights. The schedule is the single process's
//! ([`PassSchedule`]), so the same budget stops each at the same samples, and a render
//! of `S` samples a pixel equals the one-shot render at `spp = S`.
//!
//! Workers keep their films between chunks (each commit covers every sample bag of the
//! phase so far), so faults are handled as in a one-batch phase: an Accum worker's death
//! replays its sample bags, and a render continued from its journal continues the chunk
//! in the system.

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
    /// The next image only sets `last`: a render continued from its journal, whose first
    /// image holds the chunks before the restart too.
    baseline: bool,
}

impl ChunkNoise {
    fn new(pixels: usize, baseline: bool) -> ChunkNoise {
        ChunkNoise {
            noise: BatchNoise::new(glam::UVec2::new(pixels as u32, 1)),
            last: vec![(0.0, 0.0); pixels],
            baseline,
        }
    }

    /// The chunk of `n` samples a pixel that `a` (the image so far, with its weights)
    /// ends: its pixel means are what the image gained over the last one.
    fn add(&mut self, a: &Assembled, n: u32) {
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
    /// The schedule said stop: the phase ends.
    ended: bool,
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
    /// The chunk in the system is done and every worker committed: assemble the films
    /// so far (true: the phase waits for that), or, once the schedule said stop, let the
    /// phase end (false).
    pub(super) fn chunk_done(&mut self) -> bool {
        if self.previewing.is_some() || self.preview_pending {
            return true;
        }
        let Some(ch) = self.chunks.as_mut() else {
            return false;
        };
        if ch.ended {
            return false;
        }
        let current = ch.current.clone();
        ch.sched
            .finished(current.clone(), ch.t0.elapsed().as_secs_f64());
        let weights = ch.noise.is_some();
        let Some(p) = self.phase.as_ref() else {
            return false;
        };
        let size = p.manifest.film.bounds.size();
        // The films so far, as the phase's end would read them; every pixel has the
        // samples of the chunks done.
        let mut films = p.retired.clone();
        films.extend(
            self.conns
                .values()
                .filter(|c| c.core.is_some())
                .filter_map(|c| c.film.as_ref().map(|f| f.parts.clone())),
        );
        self.previewing = Some(Assembly {
            size: (size.x, size.y),
            spp: current.end,
            imaging_ratio: p.manifest.film.imaging_ratio,
            films,
            weights,
        });
        true
    }

    /// A chunk's films, if they wait to be assembled (the watchdog reads them).
    pub(super) fn take_preview_assembly(&mut self) -> Option<Assembly> {
        let a = self.previewing.take()?;
        self.preview_pending = true;
        Some(a)
    }

    /// A chunk's films assembled: the noise estimate takes the chunk, and the schedule
    /// says what next: another chunk (the image is the preview), or the end of the phase
    /// with this image. A film that cannot be read fails the job, as at a phase's end.
    pub(super) fn preview_assembled(&mut self, r: Result<Assembled, AssembleError>) {
        self.preview_pending = false;
        if self.stage != Stage::Running {
            return;
        }
        let a = match r {
            Ok(a) => a,
            Err(e) => return self.fail(format!("assembling the films of a chunk: {e}")),
        };
        let Some(seconds) = self.chunks.as_ref().map(Chunks::seconds) else {
            return;
        };
        let Some(Chunks {
            sched,
            current,
            noise,
            ended,
            ..
        }) = self.chunks.as_mut()
        else {
            return;
        };
        let spp = current.end;
        if let Some(n) = noise.as_mut() {
            n.add(&a, current.len() as u32);
        }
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
                // The image is this one: the phase ends without reading the films again.
                self.end_phase();
                if let Some(f) = self.finishing.as_mut() {
                    f.assembly = None;
                }
                return self.assembled(Ok(a));
            }
        };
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
        self.start_chunk(next);
    }

    /// Send out the camera bags of samples `samples`.
    fn start_chunk(&mut self, samples: Range<u32>) {
        let (Some(p), Some(ch)) = (self.phase.as_mut(), self.chunks.as_mut()) else {
            return;
        };
        ch.current = samples.clone();
        ch.t0 = Instant::now();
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
