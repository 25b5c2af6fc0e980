//! Progress reporting of a training run (the loop of official-spec.md §10): the
//! [`TrainProgress`] hooks ([`NoProgress`], the CLI's indicatif [`BarProgress`]) and what they
//! are given: one [`StepRecord`] per step (a `metrics.jsonl` line) and the [`TrainSummary`] of
//! the run with its [`StopReason`].

use std::path::{Path, PathBuf};

/// Loss values of one step.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossParts {
    /// Total.
    pub loss: f32,
    /// Alignment (all layers, weighted).
    pub loss_fsa: f32,
    /// Occupancy CE.
    pub loss_occ: f32,
    /// Depth BCE (weighted).
    pub loss_depth: f32,
    /// Image semantic CE (weighted; `None` unless `image_semantic_weight > 0`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loss_semantic: Option<f32>,
    /// RMS of the alignment targets (the frozen encoder's features of the future frames;
    /// `None` in stage 1). Near zero means the targets carry no information: see
    /// [`FSA_TARGET_RMS_WARN`](crate::trainer::FSA_TARGET_RMS_WARN).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fsa_target_rms: Option<f32>,
}

/// One metrics line (`metrics.jsonl`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepRecord {
    /// Step number (1-based, after the update).
    pub step: u64,
    /// Epoch.
    pub epoch: u64,
    /// Losses.
    #[serde(flatten)]
    pub losses: LossParts,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
    /// Base learning rate used.
    pub lr: f64,
    /// Wall-clock seconds of this step (incl. waiting for data).
    pub step_s: f64,
    /// Seconds spent waiting for the loader.
    pub data_wait_s: f64,
    /// Samples per second of this step.
    pub samples_per_s: f64,
}

/// Why training stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// All epochs done.
    Epochs,
    /// `max_steps` reached.
    MaxSteps,
    /// Time budget spent.
    TimeBudget,
    /// SIGTERM or SIGINT ([`crate::interrupt`]): the step in progress was finished and saved.
    Interrupted,
}

/// What [`train`](crate::trainer::train) returns.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainSummary {
    /// Steps done in total (across resumes).
    pub steps: u64,
    /// Steps done by this call.
    pub steps_this_run: u64,
    /// Epoch at the end.
    pub epoch: u64,
    /// Mean of the last (up to 10) total losses.
    pub final_loss: Option<f32>,
    /// First total loss of this call.
    pub first_loss: Option<f32>,
    /// Mean seconds per step of this call.
    pub mean_step_s: f64,
    /// The last checkpoint.
    pub checkpoint: Option<PathBuf>,
    /// Why it stopped.
    pub stop: StopReason,
    /// Whether it resumed.
    pub resumed_from: Option<PathBuf>,
}

/// Progress reporting hooks (the CLI passes [`BarProgress`], tests [`NoProgress`]).
pub trait TrainProgress {
    /// Called before a run of a multi-run driver ([`crate::demo::demo_training`]) with its name.
    fn phase(&self, _name: &str) {}
    /// Called once with the number of steps planned (if known) and the first step.
    fn start(&self, _total_steps: Option<u64>, _first_step: u64) {}
    /// Called after every step.
    fn step(&self, _record: &StepRecord) {}
    /// Called when a checkpoint was written.
    fn checkpoint(&self, _path: &Path) {}
    /// Called at the end.
    fn finish(&self, _summary: &TrainSummary) {}
}

/// No output.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoProgress;
impl TrainProgress for NoProgress {}

/// An indicatif bar with loss, lr and throughput.
#[derive(Debug)]
pub struct BarProgress {
    bar: indicatif::ProgressBar,
}

impl Default for BarProgress {
    fn default() -> Self {
        let bar = indicatif::ProgressBar::new(0);
        let style = indicatif::ProgressStyle::with_template(
            "{prefix} {spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
        bar.set_style(style);
        Self { bar }
    }
}

impl TrainProgress for BarProgress {
    fn phase(&self, name: &str) {
        self.bar.reset();
        self.bar.set_prefix(name.to_string());
    }
    fn start(&self, total: Option<u64>, first: u64) {
        if let Some(t) = total {
            self.bar.set_length(t);
        }
        self.bar.set_position(first);
    }
    fn step(&self, r: &StepRecord) {
        self.bar.set_position(r.step);
        let semantic = r
            .losses
            .loss_semantic
            .map(|v| format!(" semantic {v:.4}"))
            .unwrap_or_default();
        self.bar.set_message(format!(
            "loss {:.4} (occ {:.4} fsa {:.4} depth {:.4}{semantic}) lr {:.2e} {:.2} samples/s",
            r.losses.loss,
            r.losses.loss_occ,
            r.losses.loss_fsa,
            r.losses.loss_depth,
            r.lr,
            r.samples_per_s
        ));
    }
    fn checkpoint(&self, path: &Path) {
        self.bar.println(format!("checkpoint: {}", path.display()));
    }
    fn finish(&self, s: &TrainSummary) {
        self.bar.finish_with_message(format!(
            "done: {} steps, loss {:?}, {:.3} s/step",
            s.steps, s.final_loss, s.mean_step_s
        ));
    }
}
