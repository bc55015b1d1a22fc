//! The loss and PSNR curves of a run, kept with it (`history.json`) so that a reopened or
//! resumed run shows its whole training, not only what came after the reopening.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The history file in a run folder.
pub const HISTORY_FILE: &str = "history.json";

/// Points a series keeps in the file; longer ones are thinned evenly (the plots thin them anyway).
const STORED_POINTS: usize = 4096;

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainingHistory {
    /// `[iteration, loss, PSNR of the step's training view]`, one per step (thinned on disk).
    pub steps: Vec<[f32; 3]>,
    /// `[iteration, mean test-view PSNR]` of each evaluation.
    pub test_psnr: Vec<[f32; 2]>,
}

impl TrainingHistory {
    /// Records a step; steps whose loss is not finite (skipped by the guard) are left out.
    pub fn record_step(&mut self, iteration: u32, loss: f64, psnr: f64) {
        if loss.is_finite() && psnr.is_finite() {
            self.steps.push([iteration as f32, loss as f32, psnr as f32]);
        }
    }

    pub fn record_test(&mut self, iteration: u32, psnr: f64) {
        if psnr.is_finite() {
            self.test_psnr.push([iteration as f32, psnr as f32]);
        }
    }

    /// What happened up to `iteration`: a run resumed from a checkpoint at that iteration
    /// trains the later steps again.
    pub fn until(mut self, iteration: u32) -> TrainingHistory {
        let last = iteration as f32;
        self.steps.retain(|s| s[0] <= last);
        self.test_psnr.retain(|s| s[0] <= last);
        self
    }

    pub fn path(run: &Path) -> PathBuf {
        run.join(HISTORY_FILE)
    }

    /// The run's history; an empty one when the run has none (older runs) or it does not read,
    /// with the reason, since the curves are not worth refusing a run for.
    pub fn read(run: &Path) -> (TrainingHistory, Option<String>) {
        let path = Self::path(run);
        let text = match std::fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return (TrainingHistory::default(), None),
            Err(e) => return (TrainingHistory::default(), Some(format!("{}: {e}; the loss curves start empty", path.display()))),
        };
        match serde_json::from_str::<TrainingHistory>(&text) {
            Ok(h) if h.is_finite() => (h, None),
            Ok(_) => (TrainingHistory::default(), Some(format!("{}: holds values that are not finite; the loss curves start empty", path.display()))),
            Err(e) => (TrainingHistory::default(), Some(format!("{}: {e}; the loss curves start empty", path.display()))),
        }
    }

    /// Writes the history (thinned) into `run`, atomically.
    pub fn write(&self, run: &Path) -> anyhow::Result<()> {
        let stored = TrainingHistory { steps: thinned(&self.steps, STORED_POINTS), test_psnr: thinned(&self.test_psnr, STORED_POINTS) };
        let path = Self::path(run);
        crate::model::ply::write_atomic(&path, serde_json::to_string(&stored)?.as_bytes()).map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))
    }

    fn is_finite(&self) -> bool {
        self.steps.iter().flatten().chain(self.test_psnr.iter().flatten()).all(|v| v.is_finite())
    }
}

/// At most `max` points, evenly spread, always with the first and the last.
fn thinned<T: Copy>(points: &[T], max: usize) -> Vec<T> {
    if points.len() <= max || max < 2 {
        return points.to_vec();
    }
    let last = points.len() - 1;
    (0..max).map(|i| points[i * last / (max - 1)]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_keeps_the_ends_and_the_order() {
        let points: Vec<u32> = (0..10_000).collect();
        let t = thinned(&points, 100);
        assert_eq!(t.len(), 100);
        assert_eq!((t[0], t[99]), (0, 9_999));
        assert!(t.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(thinned(&points[..50], 100).len(), 50);
    }

    #[test]
    fn a_history_round_trips_and_a_resume_drops_the_later_steps() {
        let dir = std::env::temp_dir().join(format!("unilift-history-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(TrainingHistory::read(&dir), (TrainingHistory::default(), None), "no file: empty, no complaint");
        let mut h = TrainingHistory::default();
        for i in 1..=10 {
            h.record_step(i, 1.0 / i as f64, 10.0 + i as f64);
        }
        h.record_step(11, f64::NAN, 0.0);
        h.record_test(5, 20.0);
        h.record_test(10, 21.0);
        assert_eq!(h.steps.len(), 10, "a skipped step is not a point");
        h.write(&dir).unwrap();
        let (back, warning) = TrainingHistory::read(&dir);
        assert_eq!((&back, warning), (&h, None));
        let resumed = back.until(6);
        assert_eq!(resumed.steps.len(), 6);
        assert_eq!(resumed.test_psnr, vec![[5.0, 20.0]]);

        std::fs::write(TrainingHistory::path(&dir), "{ not json").unwrap();
        let (empty, warning) = TrainingHistory::read(&dir);
        assert_eq!(empty, TrainingHistory::default());
        assert!(warning.is_some_and(|w| w.contains(HISTORY_FILE)));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
