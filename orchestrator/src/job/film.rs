//! Film commits: a worker's report and film at the end of a phase, checked against the
//! sample bags it must cover.

use super::*;

impl State {
    /// A worker's phase report (and film).
    pub fn report(
        &mut self,
        id: u32,
        job_id: u64,
        report: WorkerReport,
        film: Option<(PixelBuffer, Vec<u32>, usize)>,
    ) {
        let Some(c) = self.conns.get_mut(&id) else {
            return;
        };
        if self.phase.as_ref().is_none_or(|p| p.job_id != job_id) {
            return;
        }
        c.report = Some(report);
        if let Some(f) = film {
            c.film = Some(f);
        }
        c.reported = true;
        self.check();
    }
}
