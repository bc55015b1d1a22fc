//! `unilift bench-seg`: trains every segmentation method on generated scenes, renders the test
//! views' ids, scores them with `unilift eval`'s metrics and writes a Markdown table shaped like
//! the paper's Tables 2–4 (and its ablation), with training time and speed.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;

use crate::eval::{evaluate, EvalOptions, EvalReport};
use crate::train::config::Method;

/// The methods in the order of the paper's tables: comparison systems, then the ablation ladder.
pub const ALL_METHODS: [Method; 7] =
    [Method::PlGs, Method::ContrastiveCluster, Method::CodebookBaseline, Method::PlusConcentration, Method::PlusAreaAware, Method::Unilift, Method::UniliftPaper];

#[derive(clap::Args, Debug, Clone)]
pub struct BenchSegArgs {
    /// Scene presets (`unilift synth --list`), generated into the cache on first use.
    #[arg(long, value_delimiter = ',', default_value = "messy-25,messy-100")]
    pub presets: Vec<String>,
    /// Training iterations per method.
    #[arg(long, default_value_t = 1000)]
    pub iters: u32,
    /// Methods to run (default: all, in the paper's order).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub methods: Option<Vec<Method>>,
    /// Train at this longer image side (renders and scores stay at the scene's resolution).
    #[arg(long, value_parser = crate::cli::parse_training_side)]
    pub max_side: Option<u32>,
    /// Pixels per view for the codebook terms (0 = all, as released).
    #[arg(long, default_value_t = 0)]
    pub codebook_pixels: usize,
    /// Codebook learning rate (released: 5e-4, tuned for 30,000 iterations).
    #[arg(long)]
    pub codebook_lr: Option<f32>,
    /// HDBSCAN min-cluster sizes tried for `contrastive-cluster`; the best (Replica mIoU) is
    /// reported, as the paper did for its clustering baseline.
    #[arg(long, value_delimiter = ',', default_value = "10,25,50,100,200", value_parser = crate::cli::parse_cluster_size)]
    pub cluster_sizes: Vec<usize>,
    /// Keep the RGB-only reference run of an earlier bench in the same folder.
    #[arg(long)]
    pub keep_reference: bool,
    /// Reuse finished runs of an earlier bench in the same folder (same iterations, seed, max
    /// side and codebook settings; others train again, with the reason): only render and score
    /// them again, e.g. after changing `--min-usage`.
    #[arg(long)]
    pub reuse_runs: bool,
    /// Inference leaves out codes whose training usage is below this (`min_code_usage`;
    /// default: the config default, 1e-3; 0 = every code, as released).
    #[arg(long)]
    pub min_usage: Option<f32>,
    /// Training seeds: every method trains once per seed and its row is the mean, with the
    /// mIoU of each seed beside it (the seeds after the first train into `<method>-seed<N>`).
    #[arg(long, value_delimiter = ',', default_value = "0")]
    pub seeds: Vec<u64>,
    /// Working folder (runs, renders, scores).
    #[arg(long, default_value = "bench-seg")]
    pub out: PathBuf,
    /// Replace the bench-seg section of this Markdown file (e.g. BENCHMARKS.md).
    #[arg(long)]
    pub write: Option<PathBuf>,
    /// GPU adapter: index or part of the name (see `unilift adapters`).
    #[arg(long)]
    pub adapter: Option<String>,
}

/// One method's scores on one scene.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct MethodResult {
    pub method: String,
    pub miou: f64,
    pub f_score: f64,
    pub pq_scene: f64,
    pub lerf_miou: Option<f64>,
    pub lerf_mbiou: Option<f64>,
    pub pred_ids: usize,
    pub train_seconds: f64,
    pub iterations_per_second: f64,
    /// Mean seconds per iteration over the run's last tenth (`metrics.json`); absent in runs
    /// made before it was recorded.
    #[serde(default)]
    pub tail_seconds_per_iteration: Option<f64>,
    /// HDBSCAN min-cluster size picked (contrastive-cluster only).
    pub cluster_min_size: Option<usize>,
    /// With several seeds: the mIoU of each (the other fields are means).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub miou_per_seed: Vec<f64>,
}

/// The mean of one method's rows over seeds, with each seed's mIoU.
fn mean_over_seeds(rows: &[MethodResult]) -> MethodResult {
    let n = rows.len().max(1) as f64;
    let mean = |f: &dyn Fn(&MethodResult) -> f64| rows.iter().map(f).sum::<f64>() / n;
    let mean_opt = |f: &dyn Fn(&MethodResult) -> Option<f64>| rows.iter().map(f).collect::<Option<Vec<f64>>>().map(|v| v.iter().sum::<f64>() / n);
    MethodResult {
        method: rows[0].method.clone(),
        miou: mean(&|r| r.miou),
        f_score: mean(&|r| r.f_score),
        pq_scene: mean(&|r| r.pq_scene),
        lerf_miou: mean_opt(&|r| r.lerf_miou),
        lerf_mbiou: mean_opt(&|r| r.lerf_mbiou),
        pred_ids: mean(&|r| r.pred_ids as f64).round() as usize,
        train_seconds: mean(&|r| r.train_seconds),
        iterations_per_second: mean(&|r| r.iterations_per_second),
        tail_seconds_per_iteration: mean_opt(&|r| r.tail_seconds_per_iteration),
        cluster_min_size: rows[0].cluster_min_size,
        miou_per_seed: if rows.len() > 1 { rows.iter().map(|r| r.miou).collect() } else { Vec::new() },
    }
}

fn method_name(m: Method) -> String {
    clap::ValueEnum::to_possible_value(&m).map(|v| v.get_name().to_string()).unwrap_or_else(|| format!("{m:?}"))
}

fn scores(method: String, r: &EvalReport, speed: &RunSpeed) -> MethodResult {
    MethodResult {
        method,
        miou: r.replica.miou,
        f_score: r.replica.f_score,
        pq_scene: r.panoptic.pq,
        lerf_miou: r.lerf.miou,
        lerf_mbiou: r.lerf.mbiou,
        pred_ids: r.replica.pred_ids,
        train_seconds: speed.seconds,
        iterations_per_second: speed.rate,
        tail_seconds_per_iteration: speed.tail_seconds_per_iteration,
        cluster_min_size: None,
        miou_per_seed: Vec::new(),
    }
}

/// A finished run's metrics.json.
fn run_metrics(run: &Path) -> anyhow::Result<serde_json::Value> {
    let path = run.join("metrics.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))
}

/// How fast a run trained (its metrics.json).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RunSpeed {
    pub seconds: f64,
    /// Iterations per second over the whole run.
    pub rate: f64,
    pub tail_seconds_per_iteration: Option<f64>,
}

fn run_speed(run: &Path) -> anyhow::Result<RunSpeed> {
    let v = run_metrics(run)?;
    let get = |k: &str| v.get(k).and_then(|x| x.as_f64()).ok_or_else(|| anyhow::anyhow!("{}: no {k}", run.join("metrics.json").display()));
    Ok(RunSpeed { seconds: get("wall_seconds")?, rate: get("iterations_per_second")?, tail_seconds_per_iteration: get("tail_seconds_per_iteration").ok() })
}

/// Runs this binary as a child process: each training run gets a fresh process, so no GPU
/// memory or driver state carries over from one method to the next.
fn child(args: &[String]) -> anyhow::Result<()> {
    let exe = std::env::current_exe().context("locating the unilift binary")?;
    let status = std::process::Command::new(&exe).args(args).status().with_context(|| format!("starting {}", exe.display()))?;
    anyhow::ensure!(status.success(), "`unilift {}` failed ({status})", args.join(" "));
    Ok(())
}

fn path_arg(p: &Path) -> String {
    p.display().to_string()
}

fn train(args: &BenchSegArgs, scene: &Path, run: &Path, method: Option<Method>, no_segment: bool, seed: u64) -> anyhow::Result<()> {
    super::create_dir_all(run).with_context(|| format!("creating {}", run.display()))?;
    let config = run.join("bench-config.json");
    // Object masks only: the tables score object ids. The pixel budget goes through a config file.
    let defaults = crate::train::TrainConfig::default();
    let cfg = crate::train::TrainConfig {
        codebook_pixels: args.codebook_pixels,
        mask_levels: vec![crate::scene::MaskLevel::Object],
        codebook_lr: args.codebook_lr.unwrap_or(defaults.codebook_lr),
        min_code_usage: args.min_usage.unwrap_or(defaults.min_code_usage),
        seed,
        ..defaults
    };
    super::write_atomic(&config, serde_json::to_string_pretty(&cfg)?.as_bytes())?;
    let mut a: Vec<String> = vec!["train".into(), path_arg(scene), "--out".into(), path_arg(run), "--iters".into(), args.iters.to_string(), "--config".into(), path_arg(&config), "--quiet".into(), "--overwrite".into()];
    if let Some(m) = method {
        a.extend(["--method".into(), method_name(m)]);
    }
    if no_segment {
        a.push("--no-segment".into());
    }
    if let Some(s) = args.max_side {
        a.extend(["--max-side".into(), s.to_string()]);
    }
    if let Some(ad) = &args.adapter {
        a.extend(["--adapter".into(), ad.clone()]);
    }
    child(&a).with_context(|| format!("training {}", run.display()))
}

fn render_ids(args: &BenchSegArgs, scene: &Path, run: &Path, out: &Path) -> anyhow::Result<()> {
    let mut a: Vec<String> = vec!["render".into(), path_arg(run), "--scene".into(), path_arg(scene), "--split".into(), "test".into(), "--mode".into(), "ids".into(), "--out".into(), path_arg(out)];
    if let Some(u) = args.min_usage {
        a.extend(["--min-usage".into(), u.to_string()]);
    }
    if let Some(ad) = &args.adapter {
        a.extend(["--adapter".into(), ad.clone()]);
    }
    child(&a)
}

/// Re-clusters a contrastive-cluster run for each min-cluster size and keeps the best codebook.
fn sweep_clusters(args: &BenchSegArgs, scene: &Path, run: &Path) -> anyhow::Result<(EvalReport, usize)> {
    let cloud = super::render::load_model(run)?;
    let mut best: Option<(EvalReport, usize, Vec<f32>)> = None;
    for &size in &args.cluster_sizes {
        let books = super::train::cluster_codebooks(&cloud, 1, size, 0);
        write_object_codebook(run, &books[0])?;
        let ids = run.join(format!("ids-min{size}"));
        render_ids(args, scene, run, &ids)?;
        let report = evaluate(&ids, scene, &EvalOptions::default())?;
        eprintln!("  contrastive-cluster, min cluster size {size}: {} clusters, mIoU {:.3}", books[0].len() / 16, report.replica.miou);
        if best.as_ref().is_none_or(|(b, _, _)| report.replica.miou > b.replica.miou) {
            best = Some((report, size, books[0].clone()));
        }
    }
    let (report, size, book) = best.context("--cluster-sizes is empty")?;
    // The best clusters stay, with the model's ids (what export and the viewer select by).
    super::train::write_clusters(run, &super::render::model_path(run), cloud, &[crate::scene::MaskLevel::Object], &[book])?;
    Ok((report, size))
}

fn write_object_codebook(run: &Path, values: &[f32]) -> anyhow::Result<()> {
    super::train::CodebookFile::new(&[crate::scene::MaskLevel::Object], &[values.to_vec()]).write(run)
}

/// The settings a bench's runs are trained with: runs and rows of an earlier bench in the same
/// folder are reused only when they match.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct BenchSettings {
    iters: u32,
    max_side: Option<u32>,
    codebook_pixels: usize,
    codebook_lr: f32,
}

impl BenchSettings {
    fn of(args: &BenchSegArgs) -> BenchSettings {
        BenchSettings { iters: args.iters, max_side: args.max_side, codebook_pixels: args.codebook_pixels, codebook_lr: args.codebook_lr.unwrap_or(crate::train::TrainConfig::default().codebook_lr) }
    }
}

/// Why finished run `run` cannot stand for a training with these settings and `seed` (`None`:
/// it can); `segmented`: whether its codebook settings count.
fn unusable_because(settings: &BenchSettings, run: &Path, seed: u64, segmented: bool) -> Option<String> {
    let Some(iters) = run_iterations(run) else { return Some("it did not finish".into()) };
    if iters != settings.iters {
        return Some(format!("it trained {iters} iterations, not {}", settings.iters));
    }
    let Ok(config) = super::train::read_config(&run.join("config.json")) else { return Some("its config.json does not read".into()) };
    if config.seed != seed {
        return Some(format!("it trained with seed {}", config.seed));
    }
    if segmented && (config.codebook_pixels != settings.codebook_pixels || config.codebook_lr != settings.codebook_lr) {
        return Some(format!("it trained with codebook pixels {} and codebook lr {}", config.codebook_pixels, config.codebook_lr));
    }
    let max_side = super::train::RunSource::of_run(run).ok().flatten().and_then(|s| s.options.max_side);
    if max_side != settings.max_side {
        let show = |v: Option<u32>| v.map_or("the scene's own size".to_string(), |v| format!("max side {v}"));
        return Some(format!("it trained at {}, not {}", show(max_side), show(settings.max_side)));
    }
    None
}

/// The flags' values that would only fail later (in a child process, or as a meaningless row).
fn check_args(args: &BenchSegArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.iters >= 1, "--iters must be at least 1");
    anyhow::ensure!(!args.presets.is_empty(), "--presets needs at least one preset");
    anyhow::ensure!(!args.seeds.is_empty(), "--seeds needs at least one seed");
    let mut seeds = args.seeds.clone();
    seeds.sort_unstable();
    if let Some(w) = seeds.windows(2).find(|w| w[0] == w[1]) {
        anyhow::bail!("--seeds lists seed {} twice: a mean over seeds needs distinct ones", w[0]);
    }
    Ok(())
}

pub fn run(args: &BenchSegArgs) -> anyhow::Result<()> {
    check_args(args)?;
    let settings = BenchSettings::of(args);
    let methods: Vec<Method> = args.methods.clone().unwrap_or_else(|| ALL_METHODS.to_vec());
    super::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let started = Instant::now();
    let mut tables = Vec::new();
    let mut warmed = false;
    for preset in &args.presets {
        let scene = super::demo::demo_scene(preset, Some(super::demo::cache_dir().join(format!("bench-{preset}"))))?;
        let dir = args.out.join(preset);
        let masks = evaluate(&scene.join("object_mask"), &scene, &EvalOptions::default())?;
        // Rows of an earlier bench in the same folder stay, unless their method is run again or
        // they were trained with other settings.
        let mut earlier: Vec<MethodResult> = std::fs::read_to_string(dir.join("results.json")).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or_default();
        let earlier_settings: Option<BenchSettings> = std::fs::read_to_string(dir.join("settings.json")).ok().and_then(|t| serde_json::from_str(&t).ok());
        if !earlier.is_empty() && earlier_settings.as_ref() != Some(&settings) {
            eprintln!("{preset}: the rows of the earlier bench in {} were trained with other settings; they are left out", dir.display());
            earlier.clear();
        }
        let mut rows = vec![scores("input masks (per-view ids)".into(), &masks, &RunSpeed::default())];
        rows.extend(ALL_METHODS.iter().map(|&m| method_name(m)).filter(|n| !methods.iter().any(|&m| method_name(m) == *n)).filter_map(|n| earlier.iter().find(|r| r.method == n).cloned()));
        for &method in &methods {
            let name = method_name(method);
            let mut seed_rows = Vec::new();
            for (k, &seed) in args.seeds.iter().enumerate() {
                eprintln!("== {preset}: {name}, seed {seed}");
                let run = dir.join(if k == 0 { name.clone() } else { format!("{name}-seed{seed}") });
                let unusable = args.reuse_runs.then(|| unusable_because(&settings, &run, seed, true)).flatten();
                if args.reuse_runs && unusable.is_none() {
                    eprintln!("   reusing the finished run in {}", run.display());
                } else {
                    if let Some(why) = unusable.filter(|_| run.exists()) {
                        eprintln!("   training it again: {why}");
                    }
                    if !warmed {
                        // The first run of a fresh machine compiles every pipeline into the
                        // driver's shader cache; a short throw-away run pays that, not the table.
                        eprintln!("   warming the driver's shader cache (2 iterations, not timed)");
                        let warm_up = args.out.join(".warm-up");
                        train(&BenchSegArgs { iters: 2, ..args.clone() }, &scene, &warm_up, Some(method), false, seed)?;
                        let _ = std::fs::remove_dir_all(&warm_up);
                        warmed = true;
                    }
                    train(args, &scene, &run, Some(method), false, seed)?;
                }
                let speed = run_speed(&run)?;
                let row = if method == Method::ContrastiveCluster {
                    let (report, size) = sweep_clusters(args, &scene, &run)?;
                    MethodResult { cluster_min_size: Some(size), ..scores(name.clone(), &report, &speed) }
                } else {
                    let ids = run.join("ids");
                    render_ids(args, &scene, &run, &ids)?;
                    scores(name.clone(), &evaluate(&ids, &scene, &EvalOptions::default())?, &speed)
                };
                eprintln!("   mIoU {:.3} F {:.3} PQ {:.3} ({:.2} it/s)", row.miou, row.f_score, row.pq_scene, row.iterations_per_second);
                seed_rows.push(row);
            }
            rows.push(mean_over_seeds(&seed_rows));
        }
        // The RGB-only reference last, so that it, like the methods, finds the driver's shader
        // cache warm (the first run of a process otherwise pays every pipeline compile).
        let rgb_run = dir.join("rgb-only");
        let reference_unusable = unusable_because(&settings, &rgb_run, args.seeds[0], false);
        if !(args.keep_reference || args.reuse_runs) || reference_unusable.is_some() {
            match reference_unusable.filter(|_| rgb_run.exists() && (args.keep_reference || args.reuse_runs)) {
                Some(why) => eprintln!("== {preset}: RGB-only reference (trained again: {why})"),
                None => eprintln!("== {preset}: RGB-only reference"),
            }
            train(args, &scene, &rgb_run, None, true, args.seeds[0])?;
        }
        let rgb = run_speed(&rgb_run)?;
        let resolution = run_resolution(&rgb_run).unwrap_or_default();
        super::write_atomic(&dir.join("results.json"), serde_json::to_string_pretty(&rows)?.as_bytes())?;
        super::write_atomic(&dir.join("settings.json"), serde_json::to_string_pretty(&settings)?.as_bytes())?;
        tables.push(format_table(preset, &rows, &rgb, resolution));
    }
    let device = crate::gpu::GpuContext::new(args.adapter.as_deref()).map(|c| c.describe()).unwrap_or_default();
    let markdown = format!(
        "{BEGIN}\n### Segmentation benchmark (`unilift bench-seg`)\n\n{} iterations per method{}, object masks, codebook pixels per view: {}, codebook lr {}, inference min code usage {}. Device: {device}. Whole bench: {:.0} s.\n\n{}\n{END}\n",
        args.iters,
        if args.seeds.len() > 1 { format!(" and seed (seeds {}; each row is the mean over them)", args.seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")) } else { String::new() },
        if args.codebook_pixels == 0 { "all".to_string() } else { args.codebook_pixels.to_string() },
        args.codebook_lr.unwrap_or(crate::train::TrainConfig::default().codebook_lr),
        args.min_usage.unwrap_or(crate::train::TrainConfig::default().min_code_usage),
        started.elapsed().as_secs_f64(),
        tables.join("\n"),
    );
    let table_path = args.out.join("bench-seg.md");
    super::write_atomic(&table_path, markdown.as_bytes())?;
    println!("{markdown}");
    if let Some(path) = &args.write {
        // A file that is there but cannot be read as text is an error, never replaced.
        let old = match std::fs::read_to_string(path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => anyhow::bail!("{}: cannot read it as text ({e}); it is left as it was, and the table is in {}", path.display(), table_path.display()),
        };
        let updated = replace_section(&old, &markdown).map_err(|e| anyhow::anyhow!("{}: {e} (the table is in {})", path.display(), table_path.display()))?;
        super::write_atomic(path, updated.as_bytes()).with_context(|| format!("writing {}", path.display()))?;
        eprintln!("updated {}", path.display());
    }
    Ok(())
}

/// The iteration count a finished run's metrics.json records.
fn run_iterations(run: &Path) -> Option<u32> {
    Some(run_metrics(run).ok()?.get("iterations")?.as_u64()? as u32)
}

fn run_resolution(run: &Path) -> Option<[u32; 2]> {
    let v = run_metrics(run).ok()?;
    let r = v.get("resolution")?.as_array()?;
    Some([r.first()?.as_u64()? as u32, r.get(1)?.as_u64()? as u32])
}

const BEGIN: &str = "<!-- bench-seg:begin -->";
const END: &str = "<!-- bench-seg:end -->";

/// `old` with its bench-seg section replaced by `section` (appended when absent).
pub fn replace_section(old: &str, section: &str) -> Result<String, String> {
    match (old.matches(BEGIN).count(), old.matches(END).count(), old.find(BEGIN), old.find(END)) {
        (0, 0, _, _) => Ok(format!("{}\n\n{}", old.trim_end(), section)),
        (1, 1, Some(a), Some(b)) if b > a => Ok(format!("{}{}{}", &old[..a], section.trim_end(), &old[b + END.len()..])),
        (begins, ends, _, _) => Err(format!("its bench-seg markers are broken ({begins} `{BEGIN}` and {ends} `{END}`, which must be one pair in that order); mend them, then write again")),
    }
}

fn percent(v: f64) -> String {
    format!("{:.1}", 100.0 * v)
}

/// One preset's Markdown table. "time/it vs RGB" compares whole runs; "last 10 %" compares the
/// runs' last tenth of iterations, where both have densified to a similar model.
pub fn format_table(preset: &str, rows: &[MethodResult], rgb: &RunSpeed, resolution: [u32; 2]) -> String {
    let seeds = rows.iter().any(|r| !r.miou_per_seed.is_empty());
    let rgb_tail = rgb.tail_seconds_per_iteration.map(|t| format!(", last 10 %: {:.0} ms/it", 1e3 * t)).unwrap_or_default();
    let mut s = format!(
        "**{preset}** (trained at {}×{}; RGB-only training: {:.0} s, {:.2} it/s{rgb_tail})\n\n| method | mIoU | F-score | PQ^scene | LERF mIoU | LERF mBIoU | ids | train s | it/s | time/it vs RGB | last 10 % vs RGB |{}\n|---|---|---|---|---|---|---|---|---|---|---|{}\n",
        resolution[0],
        resolution[1],
        rgb.seconds,
        rgb.rate,
        if seeds { " mIoU per seed |" } else { "" },
        if seeds { "---|" } else { "" }
    );
    for r in rows {
        let opt = |v: Option<f64>| v.map(percent).unwrap_or_else(|| "–".into());
        let (secs, rate, ratio) = if r.iterations_per_second > 0.0 {
            (format!("{:.0}", r.train_seconds), format!("{:.2}", r.iterations_per_second), format!("{:.2}×", rgb.rate / r.iterations_per_second))
        } else {
            ("–".into(), "–".into(), "–".into())
        };
        let tail_ratio = match (r.tail_seconds_per_iteration, rgb.tail_seconds_per_iteration) {
            (Some(t), Some(base)) if base > 0.0 => format!("{:.2}×", t / base),
            _ => "–".into(),
        };
        let name = match r.cluster_min_size {
            Some(m) => format!("{} (min cluster {m})", r.method),
            None => r.method.clone(),
        };
        let per_seed = if !seeds {
            String::new()
        } else if r.miou_per_seed.is_empty() {
            " – |".into()
        } else {
            format!(" {} |", r.miou_per_seed.iter().map(|&m| percent(m)).collect::<Vec<_>>().join(" / "))
        };
        s += &format!(
            "| {name} | {} | {} | {} | {} | {} | {} | {secs} | {rate} | {ratio} | {tail_ratio} |{per_seed}\n",
            percent(r.miou),
            percent(r.f_score),
            percent(r.pq_scene),
            opt(r.lerf_miou),
            opt(r.lerf_mbiou),
            r.pred_ids
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn section_is_replaced_or_appended() {
        let section = format!("{BEGIN}\nnew\n{END}\n");
        let appended = replace_section("# Bench\n", &section).unwrap();
        assert!(appended.starts_with("# Bench\n\n") && appended.contains("new"));
        let replaced = replace_section(&format!("a\n{BEGIN}\nold\n{END}\nb\n"), &section).unwrap();
        assert_eq!(replaced, format!("a\n{BEGIN}\nnew\n{END}\nb\n"));
        // Broken markers are refused, not patched around.
        for broken in [format!("a\n{BEGIN}\nold\n"), format!("{END}\n{BEGIN}\n"), format!("{BEGIN}\n{END}\n{BEGIN}\n{END}\n")] {
            assert!(replace_section(&broken, &section).unwrap_err().contains("markers are broken"), "{broken}");
        }
    }

    #[test]
    fn seeds_are_averaged_and_listed() {
        let row = |miou: f64, lerf: Option<f64>| MethodResult {
            method: "unilift".into(),
            miou,
            f_score: 0.5,
            pq_scene: 0.5,
            lerf_miou: lerf,
            lerf_mbiou: lerf,
            pred_ids: 30,
            train_seconds: 100.0,
            iterations_per_second: 4.0,
            tail_seconds_per_iteration: Some(0.3),
            cluster_min_size: None,
            miou_per_seed: Vec::new(),
        };
        let mean = mean_over_seeds(&[row(0.4, Some(0.2)), row(0.5, Some(0.4)), row(0.6, None)]);
        assert!((mean.miou - 0.5).abs() < 1e-12);
        assert_eq!(mean.lerf_miou, None, "a seed without LERF prompts leaves the mean undefined");
        assert_eq!(mean.miou_per_seed, vec![0.4, 0.5, 0.6]);
        let rgb = RunSpeed { seconds: 50.0, rate: 8.0, tail_seconds_per_iteration: Some(0.2) };
        let table = format_table("messy-25", &[mean, row(0.3, None)], &rgb, [128, 96]);
        assert!(table.contains("| mIoU per seed |") && table.contains("| 40.0 / 50.0 / 60.0 |") && table.contains("| – |"), "{table}");
        assert!(table.contains("| 2.00× | 1.50× |") && table.contains("last 10 %: 200 ms/it"), "whole-run and tail ratios against RGB: {table}");
        assert!(mean_over_seeds(&[row(0.4, None)]).miou_per_seed.is_empty());
    }

    #[test]
    fn flags_that_would_fail_later_are_refused_first() {
        use clap::Parser;
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            args: BenchSegArgs,
        }
        let parse = |extra: &[&str]| Cli::try_parse_from(std::iter::once("bench-seg").chain(extra.iter().copied())).unwrap().args;
        assert!(check_args(&parse(&[])).is_ok());
        let err = check_args(&parse(&["--seeds", "0,1,0"])).unwrap_err().to_string();
        assert!(err.contains("seed 0 twice"), "{err}");
        assert!(check_args(&parse(&["--iters", "0"])).unwrap_err().to_string().contains("--iters"));
        let err = Cli::try_parse_from(["bench-seg", "--cluster-sizes", "10,1"]).err().expect("refused").to_string();
        assert!(err.contains("at least 2"), "{err}");
    }

    #[test]
    fn method_names_are_the_cli_names() {
        assert_eq!(method_name(Method::PlusAreaAware), "+area-aware");
        assert_eq!(method_name(Method::PlGs), "pl-gs");
        assert_eq!(method_name(Method::ContrastiveCluster), "contrastive-cluster");
    }
}
