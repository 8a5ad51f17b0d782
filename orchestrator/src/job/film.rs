//! Film commits: a worker's report and where its film's bands are, checked against the
//! sample bags it must cover; and the end of the job, once the films became the image.

use super::*;

/// A committed film: its row bands on the shards and how many sample bags it holds.
#[derive(Clone, Debug)]
pub struct FilmRef {
    /// Its parts.
    pub parts: Vec<FilmPart>,
    /// Sample bags it covers.
    pub bags: usize,
}

impl State {
    /// A worker's phase report (and film).
    pub fn report(&mut self, id: u32, job_id: u64, report: WorkerReport, film: Option<FilmRef>) {
        let Some(c) = self.conns.get_mut(&id) else {
            return;
        };
        if self.phase.as_ref().is_none_or(|p| p.job_id != job_id) {
            return;
        }
        c.report = Some(report);
        if let Some(f) = film {
            // The film it replaces is read by no assembly to come.
            if let Some(old) = c.film.replace(f) {
                let kept: HashSet<(u32, &str)> = c
                    .film
                    .iter()
                    .flat_map(|f| f.parts.iter().map(|p| (p.shard, p.key.as_str())))
                    .collect();
                let gone: Vec<(u32, String)> = old
                    .parts
                    .into_iter()
                    .filter(|p| !kept.contains(&(p.shard, p.key.as_str())))
                    .map(|p| (p.shard, p.key))
                    .collect();
                self.stale.extend(gone);
            }
        }
        c.reported = true;
        self.check();
    }

    /// The films to assemble once the render phase is over (taken once, by whoever reads
    /// the parts: the server's watchdog, or the tests).
    /// A render in chunks has one between chunks too: its preview.
    pub fn take_assembly(&mut self) -> Option<Assembly> {
        match self.finishing.as_mut() {
            Some(f) => {
                let a = f.assembly.take()?;
                // Read into the image, they are deleted once it is made (or failed).
                self.stale.extend(a.owned_keys());
                Some(a)
            }
            None => self.take_preview_assembly(),
        }
    }

    /// Film parts to delete from the shards: none while an assembly may read them.
    pub fn take_garbage(&mut self) -> Vec<(u32, String)> {
        if self.assembling() {
            return Vec::new();
        }
        std::mem::take(&mut self.stale)
    }

    /// Whether films are being assembled (the finished render's, or a preview's).
    pub fn assembling(&self) -> bool {
        self.finishing.is_some() || self.previewing.is_some() || self.preview_pending
    }

    /// The assembly's outcome: the job succeeds with the image (or, between chunks, the
    /// preview is new and the next chunk goes out), or fails saying why.
    pub fn assembled(&mut self, r: Result<Assembled, AssembleError>) {
        if self.preview_pending {
            return self.preview_assembled(r);
        }
        let Some(Finishing { render, .. }) = self.finishing.take() else {
            return;
        };
        if self.stage != Stage::Running {
            return;
        }
        match r {
            Ok(a) => {
                self.event(format!(
                    "image assembled ({}x{})",
                    a.image.width, a.image.height
                ));
                let (spp, stopped, error) = match &self.chunks {
                    Some(c) => {
                        let (spp, why, error) = c.outcome();
                        (spp, Some(why), error)
                    }
                    None => (self.plan.manifest.settings.spp, None, None),
                };
                self.result = Some(JobResult {
                    image: a.image,
                    sample_counts: a.sample_counts,
                    spp,
                    stopped,
                    error,
                    allocation: self.allocation.clone().unwrap_or_else(|| Allocation {
                        workers: Vec::new(),
                        per_service: Vec::new(),
                        work: Vec::new(),
                    }),
                    profile: self.profile.take(),
                    render,
                    events: self.events.clone(),
                });
                self.stage = Stage::Succeeded;
                self.stop_all("the job succeeded");
            }
            Err(e) => self.fail(e.to_string()),
        }
    }
}
