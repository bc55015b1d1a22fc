//! Generated benchmark scenes with exact instance ground truth (`unilift synth`).
//!
//! A room (textured floor, walls and ceiling) with objects — primitives and 2–3 part composites,
//! small and large, free-standing, touching or stacked — is ray traced from cameras on two rings
//! and among the objects. Besides the photos and cameras (COLMAP text and transforms.json) a scene
//! folder holds exact labels and SAM-like masks made from them:
//!
//! ```text
//! images/<stem>.png              sRGB photos
//! sparse/0/*.txt, transforms.json the same cameras (and initial points) in both layouts
//! splits.json                    train / test stems
//! gt_instance/<stem>.png         16-bit object ids, consistent across views, 0 = room
//! gt_part/, gt_group/            16-bit part ids and object-group ids (same conventions)
//! object_mask/<stem>.png         SAM-like masks of objects: ids shuffled per view, 0 = none
//! object_mask_fine/              ... of parts
//! object_mask_coarse/            ... of groups of objects
//! meta.json                      preset, seed, noise parameters and statistics, object list
//! timing.json                    render time (kept apart so the rest is byte-for-byte reproducible)
//! ```

pub mod geometry;
pub mod layout;
pub mod masks;
mod output;
pub mod presets;
pub mod raytrace;
pub mod texture;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use glam::Vec3;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::Serialize;

use crate::model::ply::write_atomic;
use crate::scene::{colmap, split, transforms, Camera, PointCloud};
pub use masks::NoiseStats;
pub use presets::{NoiseParams, Preset};

/// Generate a synthetic benchmark scene with exact instance ground truth and SAM-like masks.
///
/// Ray-traces a room full of objects from cameras on two rings and among the objects, and writes
/// a scene folder: `images/` (PNG), `sparse/0/` (COLMAP text) and `transforms.json` (the same
/// cameras), `splits.json`, `gt_instance/` (16-bit object ids, consistent across views, 0 = room),
/// `gt_part/` and `gt_group/`, SAM-like masks `object_mask/` (objects), `object_mask_fine/`
/// (parts) and `object_mask_coarse/` (groups of objects) with ids shuffled per view, and
/// `meta.json` (objects, noise parameters and measured noise). `--list` shows the presets.
#[derive(clap::Args, Debug, Clone)]
pub struct SynthArgs {
    /// Output scene folder (required unless `--list`). It must be empty or a scene written by
    /// `unilift synth` (whose files are then replaced).
    #[arg(required_unless_present = "list")]
    pub out: Option<PathBuf>,
    /// Scene recipe (required unless `--list`): tiny, messy-25, messy-50, messy-100, messy-500,
    /// replica-like.
    #[arg(long, required_unless_present = "list")]
    pub preset: Option<String>,
    /// Random seed; the same preset, overrides and seed give byte-identical files
    /// (except timing.json).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Number of objects (overrides the preset).
    #[arg(long)]
    pub objects: Option<usize>,
    /// Number of views (overrides the preset).
    #[arg(long)]
    pub views: Option<usize>,
    /// Image width in pixels; the height is 3/4 of it (overrides the preset).
    #[arg(long)]
    pub res: Option<u32>,
    /// Describe the presets and exit.
    #[arg(long)]
    pub list: bool,
}

/// Everything that decides a generated scene.
#[derive(Clone, Debug)]
pub struct SynthConfig {
    pub preset: Preset,
    pub seed: u64,
    pub objects: usize,
    pub views: usize,
    pub width: u32,
    pub height: u32,
    /// Show a progress bar while rendering.
    pub progress: bool,
}

impl SynthConfig {
    /// The preset's own numbers.
    pub fn from_preset(name: &str, seed: u64) -> anyhow::Result<SynthConfig> {
        let Some(preset) = presets::find(name) else {
            let names: Vec<&str> = presets::presets().iter().map(|p| p.name).collect();
            bail!("unknown preset {name:?}; the presets are {}", names.join(", "));
        };
        Ok(SynthConfig {
            seed,
            objects: preset.objects,
            views: preset.views,
            width: preset.res,
            height: presets::image_height(preset.res),
            progress: false,
            preset,
        })
    }

    fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(self.objects >= 1, "--objects must be at least 1");
        anyhow::ensure!(self.objects <= 20_000, "--objects {} is too many (ids are 16-bit and parts count too)", self.objects);
        anyhow::ensure!(self.views >= 2, "--views must be at least 2 (one train and one test view)");
        anyhow::ensure!((16..=4096).contains(&self.width), "--res must be between 16 and 4096 pixels");
        Ok(())
    }
}

/// What `generate` wrote.
#[derive(Clone, Debug, Serialize)]
pub struct SynthReport {
    pub out: PathBuf,
    pub preset: String,
    pub seed: u64,
    pub width: u32,
    pub height: u32,
    pub views: usize,
    pub train: Vec<String>,
    pub test: Vec<String>,
    pub objects: usize,
    pub parts: usize,
    pub groups: usize,
    pub points: usize,
    /// Seconds spent ray tracing.
    pub render_seconds: f64,
    /// Seconds for the whole generation (layout, rendering, masks, files).
    pub total_seconds: f64,
    /// Noise statistics per mask folder.
    pub noise: BTreeMap<String, NoiseStats>,
    /// The cameras, in view order (stems "0000", "0001", ...).
    pub cameras: Vec<Camera>,
}

/// Mask levels: folder, the unit labels they are made from, and the finer labels they split along.
#[derive(Clone, Copy, PartialEq)]
enum Level {
    Object,
    Fine,
    Coarse,
}
const LEVELS: [(Level, &str); 3] =
    [(Level::Object, "object_mask"), (Level::Fine, "object_mask_fine"), (Level::Coarse, "object_mask_coarse")];

const OUR_DIRS: [&str; 8] =
    ["images", "gt_instance", "gt_part", "gt_group", "object_mask", "object_mask_fine", "object_mask_coarse", "sparse"];
const OUR_FILES: [&str; 5] = ["transforms.json", "splits.json", "meta.json", "timing.json", IN_PROGRESS];
/// Written first and removed after `meta.json`: a folder holding it is a generation cut short,
/// which a new one may replace as it replaces a finished scene.
const IN_PROGRESS: &str = ".unilift-synth-in-progress";
const GENERATOR: &str = "unilift synth";

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// An independent random stream per (seed, purpose, view), so results do not depend on order.
fn stream(seed: u64, purpose: u64, view: usize) -> SmallRng {
    SmallRng::seed_from_u64(splitmix(splitmix(seed) ^ splitmix(purpose << 32 | view as u64)))
}

/// Whether `dir` holds nothing but (nested) empty folders, as a failed run leaves it.
fn holds_no_files(dir: &Path) -> std::io::Result<bool> {
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        if !path.is_dir() || !holds_no_files(&path)? {
            return Ok(false);
        }
    }
    Ok(true)
}

/// Makes `out` ready: creates it, or clears the files of an earlier `unilift synth` run.
fn prepare_out(out: &Path) -> anyhow::Result<()> {
    if out.exists() {
        anyhow::ensure!(out.is_dir(), "{}: exists and is not a folder", out.display());
        let empty = holds_no_files(out).with_context(|| format!("{}: cannot list", out.display()))?;
        if !empty {
            let meta = out.join("meta.json");
            let ours = out.join(IN_PROGRESS).is_file()
                || std::fs::read_to_string(&meta)
                    .ok()
                    .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
                    .is_some_and(|v| v.get("generator").and_then(|g| g.as_str()) == Some(GENERATOR));
            if !ours {
                bail!("{}: folder is not empty and is not a scene written by `unilift synth`; choose an empty or new folder", out.display());
            }
            for d in OUR_DIRS {
                let p = out.join(d);
                if p.exists() {
                    std::fs::remove_dir_all(&p).with_context(|| format!("{}: cannot remove the old copy", p.display()))?;
                }
            }
            for f in OUR_FILES {
                let p = out.join(f);
                if p.exists() {
                    std::fs::remove_file(&p).with_context(|| format!("{}: cannot remove the old copy", p.display()))?;
                }
            }
        }
    }
    for d in OUR_DIRS {
        let p = out.join(d);
        crate::model::ply::create_dir_all(&p).with_context(|| format!("{}: cannot create", p.display()))?;
    }
    crate::model::ply::create_dir_all(&out.join("sparse/0")).with_context(|| format!("{}: cannot create", out.join("sparse/0").display()))?;
    let marker = out.join(IN_PROGRESS);
    std::fs::write(&marker, b"unilift synth is writing this scene; a folder still holding this file was cut short\n").with_context(|| format!("{}: cannot write", marker.display()))?;
    Ok(())
}

#[derive(Serialize)]
struct CameraMeta<'a> {
    stem: &'a str,
    kind: &'a str,
    split: &'a str,
    center: [f32; 3],
}

#[derive(Serialize)]
struct Meta<'a> {
    generator: &'static str,
    format_version: u32,
    preset: &'a str,
    seed: u64,
    width: u32,
    height: u32,
    views: usize,
    objects: usize,
    parts: usize,
    groups: usize,
    fov_deg: f32,
    world: &'static str,
    id_folders: BTreeMap<&'static str, &'static str>,
    mask_bits: BTreeMap<&'static str, u32>,
    room: &'a layout::Room,
    room_surfaces: [&'static str; 6],
    light: &'a layout::Light,
    noise: NoiseParams,
    noise_stats: &'a BTreeMap<String, NoiseStats>,
    preset_recipe: &'a Preset,
    cameras: Vec<CameraMeta<'a>>,
    object_list: &'a [layout::ObjectInfo],
}

/// Generates the scene described by `config` into `out`.
pub fn generate(config: &SynthConfig, out: &Path) -> anyhow::Result<SynthReport> {
    config.validate()?;
    let start = Instant::now();
    prepare_out(out)?;
    let (w, h) = (config.width, config.height);
    let mut rng = stream(config.seed, 1, 0);
    let layout = layout::build(&config.preset, config.objects, config.views, w, h, &mut rng);
    let tracer = raytrace::Tracer::new(&layout);
    let n_parts = layout.prims.len();
    let n_groups = layout.objects.iter().map(|o| o.group).max().unwrap_or(0) as usize;
    let group_of: Vec<u16> = std::iter::once(0).chain(layout.objects.iter().map(|o| o.group)).collect();

    // 16-bit masks whenever a view could hold more than 255 segments (3 pieces a unit + room).
    let bound = |units: usize| 3 * units + layout::ROOM_SURFACES.len() > 255;
    let sixteen: BTreeMap<&str, bool> = [
        ("object_mask", bound(config.objects)),
        ("object_mask_fine", bound(n_parts)),
        ("object_mask_coarse", bound(n_groups)),
    ]
    .into_iter()
    .collect();

    let stems: Vec<String> = (0..config.views).map(|i| format!("{i:04}")).collect();
    // Every `every`-th view is a test view; short runs still get one.
    let every = config.preset.test_every.min(config.views).max(2);
    let is_test = |i: usize| i % every == every / 2;
    let test: Vec<String> = stems.iter().enumerate().filter(|(i, _)| is_test(*i)).map(|(_, s)| s.clone()).collect();
    let train: Vec<String> = stems.iter().enumerate().filter(|(i, _)| !is_test(*i)).map(|(_, s)| s.clone()).collect();

    let bar = if config.progress {
        let b = indicatif::ProgressBar::new(config.views as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} views, {elapsed} (eta {eta})")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        b.set_message(format!("rendering {}", config.preset.name));
        b
    } else {
        indicatif::ProgressBar::hidden()
    };

    let mut render_seconds = 0.0;
    let mut noise: BTreeMap<String, NoiseStats> = LEVELS.iter().map(|(_, f)| (f.to_string(), NoiseStats::default())).collect();
    let mut points = PointCloud::default();
    for (i, cam) in layout.cameras.iter().enumerate() {
        let t0 = Instant::now();
        let view = raytrace::render_view(&tracer, cam);
        render_seconds += t0.elapsed().as_secs_f64();
        let stem = &stems[i];
        let file = |dir: &str| out.join(dir).join(format!("{stem}.png"));
        output::write_rgb8(&file("images"), w, h, &view.rgb)?;
        output::write_ids(&file("gt_instance"), w, h, &view.object, true)?;
        output::write_ids(&file("gt_part"), w, h, &view.part, true)?;
        let groups: Vec<u16> = view.object.iter().map(|&o| group_of[o as usize]).collect();
        output::write_ids(&file("gt_group"), w, h, &groups, true)?;

        let object: Vec<u32> = view.object.iter().map(|&v| v as u32).collect();
        let part: Vec<u32> = view.part.iter().map(|&v| v as u32).collect();
        let group: Vec<u32> = groups.iter().map(|&v| v as u32).collect();
        let results: Vec<anyhow::Result<(&str, NoiseStats)>> = LEVELS
            .par_iter()
            .enumerate()
            .map(|(k, &(level, folder))| {
                let (units, sub) = match level {
                    Level::Object => (&object, Some(part.as_slice())),
                    Level::Fine => (&part, None),
                    Level::Coarse => (&group, Some(object.as_slice())),
                };
                let labels = masks::UnitLabels { width: w as usize, height: h as usize, units, sub, room: &view.room };
                let mut rng = stream(config.seed, 10 + k as u64, i);
                let mask = masks::sam_like(&labels, &config.preset.noise, &mut rng);
                output::write_ids(&file(folder), w, h, &mask.ids, sixteen[folder])?;
                Ok((folder, masks::view_stats(units, &mask)))
            })
            .collect();
        for r in results {
            let (folder, s) = r?;
            if let Some(total) = noise.get_mut(folder) {
                total.add(&s);
            }
        }

        // Initial points: surface points seen through random pixel centres, with their colour.
        let mut prng = stream(config.seed, 2, i);
        let n_px = (w * h) as usize;
        for _ in 0..config.preset.points_per_view.min(n_px) {
            let p = prng.random_range(0..n_px);
            points.positions.push(view.position[p]);
            points.colors.push(Vec3::new(view.rgb[3 * p] as f32, view.rgb[3 * p + 1] as f32, view.rgb[3 * p + 2] as f32) / 255.0);
        }
        bar.inc(1);
    }
    bar.finish_and_clear();

    // Cameras, split and metadata last: a folder without meta.json is an interrupted run.
    let names: Vec<(String, Camera)> = stems.iter().zip(&layout.cameras).map(|(s, c)| (format!("{s}.png"), c.clone())).collect();
    let sparse = out.join("sparse/0");
    colmap::write_text(&sparse, &names, Some(&points)).with_context(|| format!("{}: cannot write COLMAP files", sparse.display()))?;
    let frames: Vec<(String, Camera)> = stems.iter().zip(&layout.cameras).map(|(s, c)| (format!("images/{s}.png"), c.clone())).collect();
    let tf = out.join("transforms.json");
    transforms::write_transforms(&tf, &frames).with_context(|| format!("{}: cannot write", tf.display()))?;
    let sp = out.join(split::SPLITS_FILE);
    split::write_splits(&sp, &train, &test).with_context(|| format!("{}: cannot write", sp.display()))?;

    let meta = Meta {
        generator: GENERATOR,
        format_version: 1,
        preset: config.preset.name,
        seed: config.seed,
        width: w,
        height: h,
        views: config.views,
        objects: config.objects,
        parts: n_parts,
        groups: n_groups,
        fov_deg: config.preset.fov_deg,
        world: "metres, z up, floor at z = 0; cameras in COLMAP axes (x right, y down, z forward)",
        id_folders: [
            ("gt_instance", "object ids (meta.object_list[].id), 0 = room"),
            ("gt_part", "part ids (object_list[].parts[].id), 0 = room"),
            ("gt_group", "group ids (object_list[].group), 0 = room"),
        ]
        .into_iter()
        .collect(),
        mask_bits: sixteen.iter().map(|(k, v)| (*k, if *v { 16 } else { 8 })).chain([("gt_instance", 16)]).collect(),
        room: &layout.room,
        room_surfaces: layout::ROOM_SURFACES,
        light: &layout.light,
        noise: config.preset.noise,
        noise_stats: &noise,
        preset_recipe: &config.preset,
        cameras: stems
            .iter()
            .enumerate()
            .map(|(i, s)| CameraMeta {
                stem: s,
                kind: layout.camera_kinds[i],
                split: if is_test(i) { "test" } else { "train" },
                center: layout.cameras[i].center().to_array(),
            })
            .collect(),
        object_list: &layout.objects,
    };
    let meta_path = out.join("meta.json");
    write_atomic(&meta_path, &serde_json::to_vec_pretty(&meta)?).with_context(|| format!("{}: cannot write", meta_path.display()))?;
    std::fs::remove_file(out.join(IN_PROGRESS)).with_context(|| format!("{}: cannot remove", out.join(IN_PROGRESS).display()))?;
    let total_seconds = start.elapsed().as_secs_f64();
    let timing = serde_json::json!({ "render_seconds": render_seconds, "total_seconds": total_seconds, "threads": rayon::current_num_threads() });
    let timing_path = out.join("timing.json");
    write_atomic(&timing_path, &serde_json::to_vec_pretty(&timing)?).with_context(|| format!("{}: cannot write", timing_path.display()))?;

    Ok(SynthReport {
        out: out.to_path_buf(),
        preset: config.preset.name.to_string(),
        seed: config.seed,
        width: w,
        height: h,
        views: config.views,
        train,
        test,
        objects: config.objects,
        parts: n_parts,
        groups: n_groups,
        points: points.positions.len(),
        render_seconds,
        total_seconds,
        noise,
        cameras: layout.cameras,
    })
}

/// `unilift synth`.
pub fn run_synth(args: &SynthArgs) -> anyhow::Result<()> {
    if args.list {
        print!("{}", presets::describe());
        return Ok(());
    }
    let (Some(out), Some(name)) = (&args.out, &args.preset) else {
        bail!("give an output folder and --preset NAME (or --list)");
    };
    let mut config = SynthConfig::from_preset(name, args.seed)?;
    if let Some(n) = args.objects {
        config.objects = n;
    }
    if let Some(v) = args.views {
        config.views = v;
    }
    if let Some(r) = args.res {
        config.width = r;
        config.height = presets::image_height(r);
    }
    config.progress = true;
    let r = generate(&config, out)?;
    println!(
        "{}: preset {} seed {}, {} objects ({} parts, {} groups), {} views ({} train, {} test) at {}x{}, {} points",
        r.out.display(),
        r.preset,
        r.seed,
        r.objects,
        r.parts,
        r.groups,
        r.views,
        r.train.len(),
        r.test.len(),
        r.width,
        r.height,
        r.points
    );
    for (folder, s) in &r.noise {
        let [lm, lg, lo] = s.logged_rates();
        let [mm, mg, mo] = s.measured_rates();
        println!("  {folder}: {} unit appearances, {} holes", s.units, s.holes);
        println!("    missed: {lm:.2} of small units (measured in the masks: {mm:.2})");
        println!("    merges started by {lg:.2} of units with a neighbour; {mg:.2} of all units end up merged");
        println!("    over-segmented: {lo:.2} of eligible units; {mo:.2} of all units measured split");
    }
    println!("rendered in {:.1} s, {:.1} s in all", r.render_seconds, r.total_seconds);
    Ok(())
}

#[cfg(test)]
mod tests;
