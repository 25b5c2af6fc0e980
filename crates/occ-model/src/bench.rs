//! `forecastocc bench`: one timed inference forward of a configuration (random weights,
//! synthetic input, batch 1) with the per-stage wall time ([`StageTimes`]), the analytic FLOP
//! estimate ([`crate::flops`]), achieved GFLOP/s and the process's peak resident memory; and,
//! with `streaming`, the forecast after one new frame when the older frames' image encodings
//! are buffered ([`crate::streaming`]).
//!
//! The JSON form ([`BenchReport`], serde) is what `tools/bench_pytorch.py --rust FILE` reads.
//! Spec: official-spec.md §1.9 (shapes).

use std::time::Instant;

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use serde::Serialize;

use crate::ForecastOccConfig;
use crate::device::{DeviceChoice, DeviceError};
use crate::engine::{Engine, KernelMode};
use crate::flops::{FlopOptions, estimate};
use crate::forecastocc::{ForecastOcc, ForwardMode, StageTimes, synthetic_input};
use crate::precision::Precision;
use crate::streaming::StreamingForecaster;

/// What to run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BenchOptions {
    /// Name printed in the report (preset name or config file).
    pub name: String,
    /// Which CPU implementation runs ([`KernelMode`]).
    pub kernels: KernelMode,
    /// Timed forwards; the fastest is reported (all totals are kept).
    pub repeat: usize,
    /// Also time a streaming forecast.
    pub streaming: bool,
    /// Where it runs ([`crate::device`]).
    pub device: DeviceChoice,
    /// The float precision ([`crate::precision`]; reduced on a GPU kind only).
    pub precision: Precision,
}

/// One stage of one run.
#[derive(Debug, Clone, Serialize)]
pub struct StageReport {
    /// Stage name ([`crate::flops::STAGE_NAMES`]).
    pub name: String,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// Estimated FLOP of the work the Rust model runs in this stage.
    pub flop: f64,
    /// `flop / seconds / 1e9` (0 when the stage has no FLOP).
    pub gflops: f64,
}

/// The streaming measurement.
#[derive(Debug, Clone, Serialize)]
pub struct StreamingReport {
    /// Seconds to encode the new frame's images.
    pub encode_s: f64,
    /// Encode + forecast from the buffer.
    pub total_s: f64,
    /// `total_s` / the full forecast's `total_s`.
    pub ratio_to_full: f64,
    /// Per stage (image_encoder = the new frame only).
    pub stages: Vec<StageReport>,
}

/// Everything `bench` measured.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Configuration name.
    pub preset: String,
    /// Device description.
    pub device: String,
    /// `fast` (CPU kernels with Winograd), `direct` (kernels, no Winograd) or `stock` (burn ops).
    pub kernels: String,
    /// The float precision of weights and arithmetic (`f32`, `f16`, `bf16`).
    #[serde(default)]
    pub precision: String,
    /// Worker threads of the rayon pool (burn-flex and the kernels).
    pub threads: usize,
    /// CPU model (`/proc/cpuinfo`).
    pub cpu: String,
    /// The CPU has AVX-512F (gemm then uses its AVX-512 kernels).
    pub avx512: bool,
    /// Model construction + parameter initialisation, seconds.
    pub init_s: f64,
    /// Compiling the CPU engine (folding the weights once), seconds; 0 on the stock ops.
    pub compile_s: f64,
    /// Fastest full forward (sum of the stages), seconds.
    pub total_s: f64,
    /// Every timed full forward's total.
    pub all_totals_s: Vec<f64>,
    /// Wall-clock seconds of the fastest forward including the read-back of its arg-max: on a
    /// GPU the stage times are mostly launch times (the work runs asynchronously until the
    /// read-back), so this is the number to compare there.
    #[serde(default)]
    pub wall_s: f64,
    /// Estimated FLOP of the full forward.
    pub total_flop: f64,
    /// Peak resident memory of the process (`VmHWM`), bytes.
    pub peak_rss_bytes: Option<u64>,
    /// Stages of the fastest full forward.
    pub stages: Vec<StageReport>,
    /// The streaming forecast, when asked for.
    pub streaming: Option<StreamingReport>,
}

struct Materialize;

impl ModuleVisitor for Materialize {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let _ = param.val();
    }
}

/// Initialises every lazily initialised parameter of `module`, so that initialisation is not
/// timed as the first forward.
pub fn materialize<M: Module>(module: &M) {
    module.visit(&mut Materialize);
}

/// Peak resident set size of this process (Linux `VmHWM`), bytes.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

fn has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

fn stage_reports(times: &StageTimes, flops: &crate::flops::FlopEstimate) -> Vec<StageReport> {
    times
        .stages()
        .iter()
        .map(|&(name, seconds)| {
            let flop = flops.stage(name).unwrap_or(0.0);
            StageReport {
                name: name.to_string(),
                seconds,
                flop,
                gflops: if flop > 0.0 && seconds > 0.0 {
                    flop / seconds / 1e9
                } else {
                    0.0
                },
            }
        })
        .collect()
}

/// Runs the benchmark on [`BenchOptions::device`] with randomly initialised weights;
/// `progress` receives one line per step.
///
/// # Errors
/// A device that cannot be built ([`DeviceChoice::device`]).
pub fn run_bench(
    cfg: &ForecastOccConfig,
    opts: &BenchOptions,
    progress: impl FnMut(&str),
) -> Result<BenchReport, DeviceError> {
    bench_inner(cfg, None, opts, progress)
}

/// [`run_bench`] with given weights (`model` built from `cfg`, e.g. the official checkpoint;
/// moved to the benchmark's device).
///
/// # Errors
/// As [`run_bench`].
pub fn run_bench_model(
    cfg: &ForecastOccConfig,
    model: ForecastOcc,
    opts: &BenchOptions,
    progress: impl FnMut(&str),
) -> Result<BenchReport, DeviceError> {
    bench_inner(cfg, Some(model), opts, progress)
}

fn bench_inner(
    cfg: &ForecastOccConfig,
    model: Option<ForecastOcc>,
    opts: &BenchOptions,
    mut progress: impl FnMut(&str),
) -> Result<BenchReport, DeviceError> {
    let device = opts.device.device()?;
    opts.precision.check_device(opts.device, &device)?;
    let t = Instant::now();
    let model = opts.precision.cast_model(match model {
        Some(m) => m.to_device(&device),
        None => cfg.init(&device),
    });
    materialize(&model);
    let init_s = t.elapsed().as_secs_f64();
    progress(&format!("model ready in {init_s:.1} s"));
    let t = Instant::now();
    let engine = Engine::new(model, opts.kernels);
    let compile_s = t.elapsed().as_secs_f64();
    progress(&format!(
        "engine `{}` compiled in {compile_s:.2} s",
        engine.kernels()
    ));
    let input = synthetic_input(cfg, 1, false, &device);
    let flops = estimate(cfg, FlopOptions::default());
    let mut best: Option<StageTimes> = None;
    let mut all = Vec::new();
    let mut wall_s = f64::INFINITY;
    for k in 0..opts.repeat.max(1) {
        let t = Instant::now();
        let (out, times) = engine.forward_timed(&input, ForwardMode::Inference);
        drop(out.future_occupancy().into_data());
        let wall = t.elapsed().as_secs_f64();
        progress(&format!(
            "forward {}: {:.2} s ({wall:.2} s with the read-back)",
            k + 1,
            times.total_s()
        ));
        all.push(times.total_s());
        wall_s = wall_s.min(wall);
        if best.is_none_or(|b| times.total_s() < b.total_s()) {
            best = Some(times);
        }
    }
    let best = best.expect("at least one forward");
    let streaming = opts.streaming.then(|| {
        let [_, f, n, _, h, w] = input.images.dims();
        let frame = |k: usize| input.images.clone().narrow(1, k, 1).reshape([n, 3, h, w]);
        let keys: Vec<String> = (0..f).map(|k| format!("t-{k}")).collect();
        let mut stream = StreamingForecaster::new(&engine);
        // the older frames were encoded when they arrived
        for k in (1..f).rev() {
            stream.push(&keys[k], frame(k));
        }
        let t = Instant::now();
        let encode_s = stream.push(&keys[0], frame(0));
        let window: Vec<&str> = keys.iter().map(|s| s.as_str()).collect();
        let mut times = StageTimes::default();
        let out = stream
            .forecast(&window, &input.geometry[0], &mut times)
            .expect("every frame of the window was pushed");
        drop(out.future_occupancy().into_data());
        let total_s = t.elapsed().as_secs_f64();
        times.image_encoder_s += encode_s;
        progress(&format!("streaming forecast: {total_s:.2} s"));
        let sflops = estimate(
            cfg,
            FlopOptions {
                streaming: true,
                ..FlopOptions::default()
            },
        );
        StreamingReport {
            encode_s,
            total_s,
            ratio_to_full: total_s / best.total_s(),
            stages: stage_reports(&times, &sflops),
        }
    });
    Ok(BenchReport {
        preset: opts.name.clone(),
        device: match opts.device {
            DeviceChoice::Cpu => format!("cpu (burn flex), {}", cpu_model()),
            gpu => format!("{gpu} (burn wgpu)"),
        },
        kernels: engine.kernels().name().into(),
        precision: opts.precision.to_string(),
        threads: rayon::current_num_threads(),
        cpu: cpu_model(),
        avx512: has_avx512(),
        init_s,
        compile_s,
        total_s: best.total_s(),
        all_totals_s: all,
        wall_s,
        total_flop: flops.total(),
        peak_rss_bytes: peak_rss_bytes(),
        stages: stage_reports(&best, &flops),
        streaming,
    })
}

impl BenchReport {
    /// The report as a Markdown table (one row per stage).
    pub fn table_markdown(&self) -> String {
        let mut s = format!(
            "{} on {} ({} threads, kernels {}, {}, AVX-512 {})\n\n",
            self.preset,
            self.device,
            self.threads,
            self.kernels,
            self.precision,
            if self.avx512 { "yes" } else { "no" }
        );
        let stream = self.streaming.as_ref();
        s.push_str("| stage | seconds | GFLOP | GFLOP/s |");
        if stream.is_some() {
            s.push_str(" streaming s |");
        }
        s.push_str("\n|---|---:|---:|---:|");
        if stream.is_some() {
            s.push_str("---:|");
        }
        s.push('\n');
        for (i, st) in self.stages.iter().enumerate() {
            s.push_str(&format!(
                "| {} | {:.2} | {:.1} | {:.1} |",
                st.name,
                st.seconds,
                st.flop / 1e9,
                st.gflops
            ));
            if let Some(r) = stream {
                s.push_str(&format!(" {:.2} |", r.stages[i].seconds));
            }
            s.push('\n');
        }
        s.push_str(&format!(
            "| **total** | **{:.2}** | {:.1} | {:.1} |",
            self.total_s,
            self.total_flop / 1e9,
            self.total_flop / self.total_s.max(1e-9) / 1e9
        ));
        if let Some(r) = stream {
            s.push_str(&format!(
                " **{:.2}** ({:.2}x) |",
                r.total_s, r.ratio_to_full
            ));
        }
        s.push('\n');
        s.push_str(&format!(
            "\nfastest forward with the read-back of its arg-max: {:.2} s wall\n",
            self.wall_s
        ));
        if let Some(b) = self.peak_rss_bytes {
            s.push_str(&format!(
                "\npeak resident memory {:.2} GiB; model init {:.1} s; engine compiled in {:.2} s\n",
                b as f64 / (1u64 << 30) as f64,
                self.init_s,
                self.compile_s
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiny_bench_reports_every_stage_and_a_streaming_ratio() {
        let cfg = ForecastOccConfig::tiny();
        let opts = BenchOptions {
            name: "tiny".into(),
            kernels: KernelMode::Fast,
            repeat: 2,
            streaming: true,
            device: DeviceChoice::Cpu,
            precision: Precision::F32,
        };
        let mut lines = 0;
        let r = run_bench(&cfg, &opts, |_| lines += 1).expect("cpu");
        assert_eq!(r.all_totals_s.len(), 2);
        assert!(r.wall_s >= r.total_s && r.wall_s.is_finite());
        assert!(r.all_totals_s.iter().all(|&t| t >= r.total_s));
        let names: Vec<&str> = r.stages.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, crate::flops::STAGE_NAMES);
        let sum: f64 = r.stages.iter().map(|s| s.seconds).sum();
        assert!((sum - r.total_s).abs() < 1e-9);
        assert!(r.total_flop > 0.0 && r.stages[0].flop > 0.0);
        let s = r.streaming.as_ref().expect("streaming asked for");
        assert!(
            s.stages[0].flop < r.stages[0].flop,
            "one frame encoded of four"
        );
        assert!(s.ratio_to_full > 0.0);
        assert_eq!(lines, 5, "model, engine, two forwards, streaming");
        let table = r.table_markdown();
        assert!(table.contains("| encoder_3d_backbone |") && table.contains("streaming s"));
    }
}
