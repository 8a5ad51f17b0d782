//! A render phase in chunks of samples ([`JobPlan::chunks`]): the camera bags of one
//! chunk at a time; when a chunk's work is done and the Accum workers committed, the
//! films so far are assembled into the preview and the next chunk goes out, or, once the
//! schedule says stop (every sample taken, or the time limit), the phase ends with the
//! image of the samples reached. The schedule is the single process's
//! ([`PassSchedule`]), so the same budget stops each at the same samples, and a render
//! of `S` samples a pixel equals the one-shot render at `spp = S`.
//!
//! Workers keep their films between chunks (each commit covers every sample bag of the
//! phase so far), so faults are handled as in a one-batch phase: an Accum worker's death
//! replays its sample bags, and a render continued from its journal continues the chunk
//! in the system.

use super::*;
use crate::plan::ChunkPlan;
use rayfarm_render::progressive::{Budget, PassSchedule, Stopped};
use std::ops::Range;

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
    /// The chunk after the one being previewed.
    next: Option<Range<u32>>,
}

impl Chunks {
    /// The schedule of a render phase of `spp` samples a pixel: from its start, or
    /// continued from a journal whose chunk in the system is `current`, `seconds` into
    /// the render.
    pub(super) fn new(plan: &ChunkPlan, spp: u32, resumed: Option<(Range<u32>, f64)>) -> Chunks {
        let budget = Budget {
            time_limit: plan.time_limit,
            noise: None,
        };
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
            next: None,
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

    /// Samples a pixel reached and why the render stopped, once the schedule said stop.
    pub(super) fn outcome(&self) -> (u32, Stopped) {
        let s = self.sched.state();
        (s.spp, s.stopped)
    }
}

impl State {
    /// The chunk in the system is done and every worker committed: assemble the preview
    /// and keep the phase for the next chunk (true), or let the phase end (false: every
    /// sample taken, or the time limit).
    pub(super) fn chunk_done(&mut self) -> bool {
        if self.previewing.is_some() || self.preview_pending {
            return true;
        }
        let Some(ch) = self.chunks.as_mut() else {
            return false;
        };
        if ch.next.is_some() {
            return true;
        }
        let current = ch.current.clone();
        ch.sched
            .finished(current.clone(), ch.t0.elapsed().as_secs_f64());
        let seconds = ch.seconds();
        let next = match ch.sched.next(seconds, &mut |_| None) {
            Ok(next) => next,
            Err(why) => {
                self.event(format!(
                    "render stopped at {} samples a pixel ({why:?}, {seconds:.1} s of rendering)",
                    current.end
                ));
                return false;
            }
        };
        ch.next = Some(next);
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
        });
        true
    }

    /// A preview's assembly, if one is waiting (the watchdog reads it).
    pub(super) fn take_preview_assembly(&mut self) -> Option<Assembly> {
        let a = self.previewing.take()?;
        self.preview_pending = true;
        Some(a)
    }

    /// The preview's outcome: the image so far, and the next chunk goes out; a film that
    /// cannot be read fails the job as at the phase's end.
    pub(super) fn preview_assembled(&mut self, r: Result<Assembled, AssembleError>) {
        self.preview_pending = false;
        if self.stage != Stage::Running {
            return;
        }
        let a = match r {
            Ok(a) => a,
            Err(e) => return self.fail(format!("assembling the preview: {e}")),
        };
        let spp = self.chunks.as_ref().map_or(0, |c| c.current.end);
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
        let Some(next) = self.chunks.as_mut().and_then(|c| c.next.take()) else {
            return;
        };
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
