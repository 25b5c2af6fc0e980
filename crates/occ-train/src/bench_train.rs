//! The training benchmark (`forecastocc bench --train`): the optimizer steps of the training loop
//! (official-spec.md §10: forward, losses, backward, global-norm clip, AdamW, EMA, and the
//! loader feeding it) timed on a real dataset, for stage 1 and for stage 2 initialised from that
//! stage 1.
//!
//! Each stage runs `warmup + steps` steps through [`crate::train`] into a scratch run folder;
//! the per-step wall times of the last `steps` give the median, mean and minimum, and the
//! process's CPU time over the same span divided by its wall time gives the cores actually used
//! (2.0 = both cores of a 2-core machine busy throughout). CPU time is read from
//! `/proc/self/stat` (user + system, all threads, in the kernel's fixed 100 Hz `USER_HZ` ticks),
//! so `cores_used` is `None` where that file does not exist.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use burn::prelude::*;

use crate::trainer::{StepRecord, TrainConfig, TrainProgress};
use crate::{Result, Stage};

/// How many steps are run and timed per stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrainBenchOptions {
    /// Steps run before timing starts (allocator, caches, the loader's first prefetch).
    pub warmup: u64,
    /// Timed steps.
    pub steps: u64,
}

impl Default for TrainBenchOptions {
    fn default() -> Self {
        Self {
            warmup: 5,
            steps: 20,
        }
    }
}

/// The timing of one stage.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageBench {
    /// `stage1` or `stage2`.
    pub stage: String,
    /// The model's name (preset, or `model file`).
    pub model: String,
    /// Learnable parameters of the model (the frozen ones of stage 2 included).
    pub parameters: usize,
    /// Batch size.
    pub batch_size: usize,
    /// Steps timed (after the warm-up).
    pub steps: u64,
    /// Median seconds per step.
    pub median_step_s: f64,
    /// Mean seconds per step.
    pub mean_step_s: f64,
    /// Fastest step.
    pub min_step_s: f64,
    /// Samples per second at the median step.
    pub samples_per_s: f64,
    /// Median seconds a step waited for the loader.
    pub median_data_wait_s: f64,
    /// CPU seconds per wall second over the timed steps (see the module docs).
    pub cores_used: Option<f64>,
}

/// What [`bench_train`] measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainBenchReport {
    /// One entry per stage run.
    pub stages: Vec<StageBench>,
    /// Threads the machine offers (`std::thread::available_parallelism`).
    pub available_cores: usize,
}

impl TrainBenchReport {
    /// The report as a Markdown table.
    pub fn table_markdown(&self) -> String {
        let mut out = String::from(
            "| stage | model | params | batch | steps | median s/step | mean | min | samples/s | \
             data wait | cores used |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
        );
        for s in &self.stages {
            out.push_str(&format!(
                "| {} | {} | {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.2} | {:.4} | {} |\n",
                s.stage,
                s.model,
                s.parameters,
                s.batch_size,
                s.steps,
                s.median_step_s,
                s.mean_step_s,
                s.min_step_s,
                s.samples_per_s,
                s.median_data_wait_s,
                s.cores_used.map_or_else(
                    || "-".into(),
                    |c| format!("{c:.2} of {}", self.available_cores)
                ),
            ));
        }
        out
    }
}

/// Process CPU time in seconds (user + system, all threads), from `/proc/self/stat`.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // the command name (field 2) may hold spaces: count from the closing parenthesis
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // fields 14 and 15 of the file (utime, stime) are 11 and 12 after the state field
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// Records every step with the process's CPU time and the wall clock at its end.
#[derive(Default)]
struct Recorder {
    steps: Mutex<Vec<(StepRecord, Option<f64>, Instant)>>,
}

impl TrainProgress for Recorder {
    fn step(&self, record: &StepRecord) {
        let at = (record.clone(), cpu_seconds(), Instant::now());
        self.steps
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(at);
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Runs `config` for `warmup + steps` steps into `run_dir` and times the last `steps`.
fn time_stage(
    name: &str,
    config: &TrainConfig,
    data_root: &Path,
    run_dir: &Path,
    opts: TrainBenchOptions,
) -> Result<(StageBench, Option<PathBuf>)> {
    let mut config = config.clone();
    config.max_steps = Some(opts.warmup + opts.steps);
    config.epochs = config.epochs.max(1_000_000);
    config.checkpoint_every = 0;
    config.resume = false;
    config.overwrite = true;
    let model_cfg = config.model_config()?;
    let parameters = learnable_parameters(&model_cfg);
    let recorder = Recorder::default();
    let summary = crate::train(&config, data_root, run_dir, &recorder)?;
    let steps = recorder
        .steps
        .into_inner()
        .unwrap_or_else(|e| e.into_inner());
    let timed: Vec<_> = steps
        .iter()
        .filter(|(r, _, _)| r.step > opts.warmup)
        .collect();
    let step_s: Vec<f64> = timed.iter().map(|(r, _, _)| r.step_s).collect();
    let med = median(step_s.clone());
    // CPU and wall time from the end of the last warm-up step to the end of the last step
    let before = steps.iter().rfind(|(r, _, _)| r.step == opts.warmup);
    let cores_used = match (before, timed.last()) {
        (Some((_, Some(c0), t0)), Some((_, Some(c1), t1))) => {
            let wall = t1.duration_since(*t0).as_secs_f64();
            (wall > 0.0).then(|| (c1 - c0) / wall)
        }
        _ => None,
    };
    let bench = StageBench {
        stage: name.into(),
        model: config.preset.clone(),
        parameters,
        batch_size: config.batch_size,
        steps: timed.len() as u64,
        median_step_s: med,
        mean_step_s: step_s.iter().sum::<f64>() / step_s.len().max(1) as f64,
        min_step_s: step_s.iter().copied().fold(f64::INFINITY, f64::min),
        samples_per_s: config.batch_size as f64 / med,
        median_data_wait_s: median(timed.iter().map(|(r, _, _)| r.data_wait_s).collect()),
        cores_used,
    };
    Ok((bench, summary.checkpoint))
}

/// Times stage 1 (`stage1`, a [`Stage::Current`] config) and then, when given, stage 2
/// (`stage2`, a [`Stage::Forecast`] config, initialised from the stage-1 run just made) on the
/// dataset at `data_root`, in scratch run folders under `work_dir`. `log` hears each stage as
/// it starts.
///
/// # Errors
/// Configs of the wrong stage, and every error of [`crate::train`].
pub fn bench_train(
    stage1: &TrainConfig,
    stage2: Option<&TrainConfig>,
    data_root: &Path,
    work_dir: &Path,
    opts: TrainBenchOptions,
    log: impl Fn(&str),
) -> Result<TrainBenchReport> {
    if stage1.stage != Stage::Current || stage2.is_some_and(|c| c.stage != Stage::Forecast) {
        return Err(crate::OccTrainError::Config(
            "bench_train: stage 1 must be a current-occupancy config and stage 2 a forecasting one"
                .into(),
        ));
    }
    let mut stages = Vec::new();
    let run1: PathBuf = work_dir.join("stage1");
    log(&format!(
        "stage 1: {} warm-up + {} timed steps",
        opts.warmup, opts.steps
    ));
    let (bench, checkpoint) = time_stage("stage1", stage1, data_root, &run1, opts)?;
    stages.push(bench);
    if let Some(stage2) = stage2 {
        let mut cfg = stage2.clone();
        cfg.init_from = checkpoint;
        log(&format!(
            "stage 2: {} warm-up + {} timed steps",
            opts.warmup, opts.steps
        ));
        stages.push(time_stage("stage2", &cfg, data_root, &work_dir.join("stage2"), opts)?.0);
    }
    Ok(TrainBenchReport {
        stages,
        available_cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
    })
}

/// The learnable parameters of a model built from `cfg` (on the CPU, without autodiff).
pub fn learnable_parameters(cfg: &occ_model::ForecastOccConfig) -> usize {
    let device = Device::flex();
    occ_model::common::count_params(&cfg.init(&device)).learnable
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_time_is_read_and_grows_with_work() {
        let a = cpu_seconds().expect("/proc/self/stat");
        let mut x = 0u64;
        let t = Instant::now();
        while t.elapsed().as_millis() < 60 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
        }
        std::hint::black_box(x);
        let b = cpu_seconds().expect("/proc/self/stat");
        assert!(b - a >= 0.02, "{a} -> {b}");
        assert!(b - a < 5.0, "{a} -> {b}");
    }

    #[test]
    fn the_median_of_even_and_odd_lists() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(Vec::new()).is_nan());
    }
}
