//! `unilift export` and `unilift paste`: headless scene edits on a run folder or PLY file.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use glam::{Quat, Vec3};

use super::render::{load_model, model_path, LevelArg};
use crate::edit::raycast::{drop_onto, GaussianBvh, RaycastOptions};
use crate::edit::{ops, Edit, EditHistory, RigidTransform, Selection};
use crate::edit::names::ObjectNames;
use crate::model::{GaussianCloud, ModelFormat};

#[derive(clap::Args, Debug, Clone)]
#[command(after_help = "Examples:\n  \
    unilift export run --ids 3,7 --out chair.ply          the Gaussians of instances 3 and 7\n  \
    unilift export run --ids 3 --invert --out rest.ply    everything but instance 3 (deletes it)\n  \
    unilift export run --clean --out plain.ply            the whole model, standard 3DGS properties only\n  \
    unilift export run --ids 3 --out chair.spz            instance 3 as compressed SPZ (~15x smaller than a PLY)\n  \
    unilift export run --out scene.sog                    the whole model as PlayCanvas SOG (SuperSplat, PlayCanvas viewers)\n  \
    unilift export run --each-object --out parts/obj.ply  every object in its own file: parts/obj_0.ply, parts/obj_3.ply ...")]
pub struct ExportArgs {
    /// A run folder (its point_cloud.ply), a SOG folder or a model file (PLY, SPZ, .splat, SOG).
    pub model: PathBuf,
    /// File to write, not the input: PLY (`.ply` or no extension), or by its extension SPZ
    /// (`.spz`, compressed), SOG (`.sog`, PlayCanvas's compressed bundle) or `.splat` (these keep
    /// no features or ids). Written to a temporary file first, then renamed.
    #[arg(long)]
    pub out: PathBuf,
    /// Instance ids to export, comma separated (e.g. `3,7`), as `unilift train` wrote them
    /// (the instance_id* properties) [default: every Gaussian].
    #[arg(long, value_delimiter = ',', value_name = "ID,..")]
    pub ids: Vec<u32>,
    /// Mask level the ids refer to (property instance_id, instance_id_fine or instance_id_coarse).
    #[arg(long, value_enum, default_value_t = LevelArg::Object)]
    pub level: LevelArg,
    /// Export every Gaussian except the selected ones (deleting the selection).
    #[arg(long, requires = "ids")]
    pub invert: bool,
    /// One file per object (with `--ids`, per listed object): `--out DIR/NAME.EXT` writes
    /// `DIR/NAME_<id>.EXT` for each id, in the format of EXT; a PLY gets that object's name.
    #[arg(long, conflicts_with = "invert")]
    pub each_object: bool,
    /// Write only the standard 3DGS properties (no obj_dc_* features, no instance ids, no other
    /// extra properties), for viewers that reject unknown properties.
    #[arg(long)]
    pub clean: bool,
    /// With `--ids`: leave out the objects' strays, Gaussians with their id apart from their
    /// main parts (small clusters elsewhere in the scene; see the README).
    #[arg(long, requires = "ids", conflicts_with = "invert")]
    pub drop_strays: bool,
    /// Allow `--out` to be the input model file and replace it (not a run folder's model, whose
    /// checkpoint and codebooks would no longer match it).
    #[arg(long)]
    pub overwrite: bool,
}

/// What `paste` and `recolour` share: the model, the instances they edit, where the whole edited
/// scene goes.
#[derive(clap::Args, Debug, Clone)]
pub struct InstanceEditArgs {
    /// A run folder (its point_cloud.ply), a SOG folder or a model file (PLY, SPZ, .splat, SOG).
    pub model: PathBuf,
    /// File to write, not the input: the whole edited scene (PLY, or SPZ / SOG / .splat by
    /// extension).
    #[arg(long)]
    pub out: PathBuf,
    /// Instance ids to edit, comma separated (e.g. `3` or `3,7`).
    #[arg(long, value_delimiter = ',', value_name = "ID,..", required = true)]
    pub ids: Vec<u32>,
    /// Mask level the ids refer to (property instance_id, instance_id_fine or instance_id_coarse).
    #[arg(long, value_enum, default_value_t = LevelArg::Object)]
    pub level: LevelArg,
    /// Edit the instances without their strays, Gaussians with their id apart from their main
    /// parts (small clusters elsewhere in the scene), which stay as they are.
    #[arg(long)]
    pub drop_strays: bool,
    /// Allow `--out` to be the input model file and replace it (not a run folder's model, whose
    /// checkpoint and codebooks would no longer match it).
    #[arg(long)]
    pub overwrite: bool,
}

impl InstanceEditArgs {
    /// The model file, its cloud, the Gaussians of the ids and the names the output keeps
    /// (read before the edit, so that a broken names file stops it early).
    fn load(&self) -> anyhow::Result<(PathBuf, GaussianCloud, Selection, ObjectNames)> {
        if self.ids.is_empty() {
            bail!("--ids needs at least one id: which instances to edit");
        }
        let path = model_path(&self.model);
        refuse_input_as_output(&self.out, &self.model, &path, self.overwrite)?;
        let cloud = load_model(&self.model)?;
        let names = input_names(&self.model, &self.out, false)?;
        let mut selection = select(&cloud, &path, &self.ids, self.level)?;
        if self.drop_strays {
            selection = without_strays(&cloud, selection, self.level, &self.describe_ids());
        }
        Ok((path, cloud, selection, names))
    }

    /// Writes the edited scene with the input's names; returns what its format left out (see
    /// [`write_output`]).
    fn write(&self, scene: &GaussianCloud, names: &ObjectNames) -> anyhow::Result<&'static str> {
        write_output(&self.out, scene, names)
    }

    /// `object-level id 3,7`, for messages.
    fn describe_ids(&self) -> String {
        describe_ids(self.level, &self.ids)
    }
}

#[derive(clap::Args, Debug, Clone)]
#[command(after_help = "The copy keeps its instance ids and features, so later selections by id include it.\n\n\
    Examples:\n  \
    unilift paste run --ids 3 --translate 1.5,0,0 --out scene.ply\n  \
    unilift paste run --ids 3 --translate -1,2,0 --rotate 0,0,1,90 --scale 0.5 --on-surface --out scene.ply")]
pub struct PasteArgs {
    #[command(flatten)]
    pub edit: InstanceEditArgs,
    #[command(flatten)]
    pub transform: TransformArgs,
}

#[derive(clap::Args, Debug, Clone)]
#[command(after_help = "The Gaussians move in place (positions, orientations, scales, SH bands rotated); the Edit tab's \
    \"Move selection\" and \"Place on surface\" on the command line.\n\n\
    Examples:\n  \
    unilift move run --ids 3 --translate 0,0.5,0 --out scene.ply\n  \
    unilift move run --ids 3 --rotate 0,0,1,45 --on-surface --out scene.ply")]
pub struct MoveArgs {
    #[command(flatten)]
    pub edit: InstanceEditArgs,
    #[command(flatten)]
    pub transform: TransformArgs,
}

/// How `paste` places its copy and `move` the instances themselves.
#[derive(clap::Args, Debug, Clone)]
pub struct TransformArgs {
    /// Move by x,y,z (world units).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true, default_value = "0,0,0", value_name = "X,Y,Z")]
    pub translate: Vec3,
    /// Rotate about the axis ax,ay,az by an angle in degrees (right-handed), around the pivot.
    #[arg(long, value_parser = parse_rotation, allow_hyphen_values = true, value_name = "AX,AY,AZ,DEG")]
    pub rotate: Option<Quat>,
    /// Scale uniformly by this factor (> 0), around the pivot.
    #[arg(long, value_parser = parse_scale, allow_hyphen_values = true, default_value = "1")]
    pub scale: f32,
    /// Centre of rotation and scaling [default: the centroid of the selected Gaussians].
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true, value_name = "X,Y,Z")]
    pub pivot: Option<Vec3>,
    /// After moving, drop the moved Gaussians along -up until their lowest point rests on the
    /// scene's surface below (Gaussians as ellipsoids at `--k-sigma`).
    #[arg(long)]
    pub on_surface: bool,
    /// The scene's up direction for `--on-surface` (synthetic scenes: z up).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true, default_value = "0,0,1", value_name = "X,Y,Z")]
    pub up: Vec3,
    /// Gaussians are ellipsoids at this many standard deviations for `--on-surface`.
    #[arg(long, value_parser = parse_scale, allow_hyphen_values = true, default_value = "2")]
    pub k_sigma: f32,
}

impl TransformArgs {
    /// The transform about `--pivot`, or about the centroid of `selection`.
    fn rigid(&self, cloud: &GaussianCloud, selection: &Selection) -> anyhow::Result<RigidTransform> {
        let pivot = match self.pivot {
            Some(p) => p,
            None => ops::centroid(cloud, selection)?.unwrap_or(Vec3::ZERO),
        };
        Ok(RigidTransform { translation: self.translate, rotation: self.rotate.unwrap_or(Quat::IDENTITY), scale: self.scale, pivot })
    }

    /// With `--on-surface`, drops the `moved` Gaussians onto the rest of the scene (an edit of
    /// their own); says where they landed.
    fn place(&self, history: &mut EditHistory, moved: &Selection) -> anyhow::Result<()> {
        if !self.on_surface {
            return Ok(());
        }
        let opts = RaycastOptions { k_sigma: self.k_sigma, ..RaycastOptions::default() };
        let scene = history.current();
        let bvh = GaussianBvh::build_excluding(scene, &opts, moved);
        match drop_onto(&bvh, scene, moved, self.up, &opts)? {
            Some((offset, hit)) => {
                history.apply(Edit::Transform { selection: moved.clone(), transform: RigidTransform::from_translation(offset) })?;
                println!(
                    "placed on Gaussian {} at ({:.3}, {:.3}, {:.3}): moved by {:.3} along up",
                    hit.index,
                    hit.point.x,
                    hit.point.y,
                    hit.point.z,
                    offset.dot(self.up.normalize())
                );
                Ok(())
            }
            None => bail!(
                "--on-surface: no surface below the moved Gaussians (a ray from their top along -up = -({}, {}, {}) hits nothing); \
                 move them over the scene with --translate, or give the scene's --up",
                self.up.x,
                self.up.y,
                self.up.z
            ),
        }
    }
}

#[derive(clap::Args, Debug, Clone)]
#[command(after_help = "Each Gaussian takes the colour scaled by its own brightness over the object's mean, so texture and \
    shading stay; view-dependent SH keeps its strength but loses the old hue.\n\n\
    Examples:\n  \
    unilift recolour run --ids 3 --rgb 0.9,0.2,0.2 --out red-chair.ply")]
pub struct RecolourArgs {
    #[command(flatten)]
    pub edit: InstanceEditArgs,
    /// The new colour as r,g,b, each 0..1.
    #[arg(long, value_parser = parse_colour, value_name = "R,G,B")]
    pub rgb: [f32; 3],
}

fn parse_colour(s: &str) -> Result<[f32; 3], String> {
    let rgb = parse_floats::<3>(s, "r,g,b")?;
    if rgb.iter().any(|c| !(0.0..=1.0).contains(c)) {
        return Err(format!("each channel must be between 0 and 1, got {s:?}"));
    }
    Ok(rgb)
}

fn parse_floats<const N: usize>(s: &str, what: &str) -> Result<[f32; N], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        return Err(format!("expected {what} ({N} comma-separated numbers), got {s:?}"));
    }
    let mut out = [0.0; N];
    for (o, p) in out.iter_mut().zip(&parts) {
        *o = p.parse::<f32>().ok().filter(|v| v.is_finite()).ok_or_else(|| format!("{p:?} is not a finite number (in {s:?})"))?;
    }
    Ok(out)
}

fn parse_vec3(s: &str) -> Result<Vec3, String> {
    parse_floats::<3>(s, "x,y,z").map(Vec3::from)
}

fn parse_rotation(s: &str) -> Result<Quat, String> {
    let [x, y, z, degrees] = parse_floats::<4>(s, "axis_x,axis_y,axis_z,degrees")?;
    let axis = Vec3::new(x, y, z).try_normalize().ok_or_else(|| format!("the rotation axis in {s:?} is zero"))?;
    Ok(Quat::from_axis_angle(axis, degrees.to_radians()))
}

fn parse_scale(s: &str) -> Result<f32, String> {
    match s.trim().parse::<f32>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("expected a positive number, got {s:?}")),
    }
}

fn level_name(level: LevelArg) -> &'static str {
    crate::edit::level_name(level.level())
}

fn ids_text(ids: &[u32]) -> String {
    ids.iter().map(u32::to_string).collect::<Vec<_>>().join(",")
}

/// The Gaussians with the given ids, or an error naming the file and the ids it has.
fn select(cloud: &GaussianCloud, path: &Path, ids: &[u32], level: LevelArg) -> anyhow::Result<Selection> {
    Selection::by_ids(cloud, level.level(), ids).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// `object-level id 3,7`, for messages.
fn describe_ids(level: LevelArg, ids: &[u32]) -> String {
    format!("{}-level id {}", level_name(level), ids_text(ids))
}

/// `--drop-strays`: the selection without each object's strays, saying how many it left out.
fn without_strays(cloud: &GaussianCloud, selection: Selection, level: LevelArg, what: &str) -> Selection {
    let kept = selection.without_strays_per_object(cloud, level.level());
    println!("{what}: {} of {} Gaussians are strays apart from its main parts, left out", selection.len() - kept.len(), selection.len());
    kept
}

/// An edit replaces the model it read only with `--overwrite`, and never a run's (its checkpoint
/// and codebooks would no longer match its model): `model` is what the user named, `input` the
/// model file read from it.
fn refuse_input_as_output(out: &Path, model: &Path, input: &Path, overwrite: bool) -> anyhow::Result<()> {
    // However the run is named (its folder, its model file) and whichever model is written there;
    // or the model of the folder read, run or not.
    let parent = out.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let is_input = super::same_path(out, input);
    let run = if parent.join(crate::cli::train::CHECKPOINT_FILE).is_file() && super::same_path(out, &crate::model::model_path(parent)) {
        Some(parent)
    } else {
        (is_input && model.is_dir()).then_some(model)
    };
    if let Some(run) = run {
        bail!("{}: --out is the model of the run {}; write the edit elsewhere (the run's checkpoint and codebooks would no longer match it)", out.display(), run.display());
    }
    if !is_input {
        return Ok(());
    }
    if !overwrite {
        bail!("{}: --out is the input model; write the result to another file, or pass --overwrite to replace the input", out.display());
    }
    Ok(())
}

/// Writes `cloud` to `out` in the format of its extension (none: PLY; see
/// [`crate::model::write_model_file`]), and `names` beside it ([`crate::edit::names::write_names`]:
/// only a PLY keeps names; empty names remove a stale names file). Returns what the format left
/// out, for the message ("" for PLY).
fn write_output(out: &Path, cloud: &GaussianCloud, names: &ObjectNames) -> anyhow::Result<&'static str> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        super::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    if ModelFormat::of(out) == ModelFormat::Sog && cloud.len() > 100_000 {
        // Its SH palette is a k-means fit: about 16 s per million Gaussians on two cores.
        eprintln!("encoding {} Gaussians as SOG (fitting the SH palette)…", cloud.len());
    }
    crate::model::write_model_file(out, cloud)?;
    crate::edit::names::write_names(out, &crate::edit::names::of_present_objects(names, cloud)).map_err(anyhow::Error::msg)?;
    Ok(ModelFormat::of(out).losses_note())
}

/// The object names saved with the input model (`X.names.json`). A broken names file is an
/// error only when the output `out` would carry them (a PLY, not `--clean`); otherwise they are
/// only shown, and an SPZ export goes ahead without them.
fn input_names(model: &Path, out: &Path, clean: bool) -> anyhow::Result<ObjectNames> {
    let names = crate::edit::names::read_names(model);
    if clean || !ModelFormat::of(out).keeps_extensions() {
        return Ok(names.unwrap_or_default());
    }
    names.map_err(anyhow::Error::msg)
}

pub fn run_export(args: &ExportArgs) -> anyhow::Result<()> {
    let path = model_path(&args.model);
    if !args.each_object {
        refuse_input_as_output(&args.out, &args.model, &path, args.overwrite)?;
    }
    let cloud = load_model(&args.model)?;
    if args.each_object {
        return export_each_object(args, &path, &cloud);
    }
    let selected = if args.ids.is_empty() { Selection::all(cloud.len()) } else { select(&cloud, &path, &args.ids, args.level)? };
    let kept = match (args.invert, args.drop_strays) {
        (true, _) => selected.invert(cloud.len()),
        (false, true) => without_strays(&cloud, selected.clone(), args.level, &describe_ids(args.level, &args.ids)),
        (false, false) => selected.clone(),
    };
    let mut out = ops::extract(&cloud, &kept)?;
    if args.clean {
        out = ops::strip_extensions(&out);
    }
    // A clean PLY carries no ids, so no names (and a stale names file beside it goes).
    let names = if args.clean { ObjectNames::new() } else { input_names(&args.model, &args.out, false)? };
    let left_out = write_output(&args.out, &out, &names)?;
    if !args.ids.is_empty() {
        println!(
            "{}: {} of {} Gaussians have {}-level id {}",
            path.display(),
            selected.len(),
            cloud.len(),
            level_name(args.level),
            ids_text(&args.ids)
        );
    }
    let what = if args.clean && left_out.is_empty() { ", standard 3DGS properties only" } else { left_out };
    println!("wrote {} Gaussians to {}{what}", out.len(), args.out.display());
    if out.is_empty() {
        eprintln!("warning: {} holds no Gaussians", args.out.display());
    }
    Ok(())
}

/// `export --each-object`: `--out DIR/NAME.EXT` → `DIR/NAME_<id>.EXT` per object.
fn export_each_object(args: &ExportArgs, path: &Path, cloud: &GaussianCloud) -> anyhow::Result<()> {
    let level = args.level.level();
    let mut objects = Selection::per_object(cloud, level).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    if !args.ids.is_empty() {
        // Unknown ids are an error naming the ids the model has.
        select(cloud, path, &args.ids, args.level)?;
        objects.retain(|id, _| args.ids.contains(id));
    }
    // A folder (existing, or named with a trailing slash) means its files (`DIR/object_<id>.ply`),
    // not `DIR_<id>.ply` beside it.
    let folder = args.out.is_dir() || args.out.as_os_str().to_string_lossy().ends_with(std::path::MAIN_SEPARATOR);
    let pattern = if folder { args.out.join("object.ply") } else { args.out.clone() };
    let stem = pattern.file_stem().and_then(|s| s.to_str()).filter(|s| !s.is_empty()).unwrap_or("object");
    let ext = pattern.extension().and_then(|e| e.to_str()).unwrap_or("ply");
    let dir = pattern.parent().unwrap_or(Path::new(""));
    let names = input_names(&args.model, &pattern, args.clean)?;
    for (id, selection) in &objects {
        let cleaned;
        let selection = if args.drop_strays {
            cleaned = without_strays(cloud, selection.clone(), args.level, &describe_ids(args.level, &[*id]));
            &cleaned
        } else {
            selection
        };
        let mut part = ops::extract(cloud, selection)?;
        if args.clean {
            part = ops::strip_extensions(&part);
        }
        let file = dir.join(format!("{stem}_{id}.{ext}"));
        let name = names.get(&(level, *id));
        // Each file names its own object (a clean PLY has no ids to name).
        let own: ObjectNames = name.filter(|_| !args.clean).map(|n| ((level, *id), n.clone())).into_iter().collect();
        refuse_input_as_output(&file, &args.model, path, args.overwrite)?;
        let left_out = write_output(&file, &part, &own)?;
        let named = name.map(|n| format!(" \"{n}\"")).unwrap_or_default();
        println!("{}-level id {id}{named}: {} Gaussians → {}{left_out}", level_name(args.level), part.len(), file.display());
    }
    println!("wrote {} objects of {} ({} Gaussians)", objects.len(), path.display(), cloud.len());
    Ok(())
}

pub fn run_paste(args: &PasteArgs) -> anyhow::Result<()> {
    let (path, cloud, selection, names) = args.edit.load()?;
    let transform = args.transform.rigid(&cloud, &selection)?;
    let mut history = EditHistory::new(cloud);
    let pasted = history.apply(Edit::Paste { selection: selection.clone(), transform })?;
    args.transform.place(&mut history, &pasted)?;
    let scene = history.current();
    let losses = args.edit.write(scene, &names)?;
    println!(
        "{}: pasted a copy of the {} Gaussians with {}; {} → {} Gaussians; wrote {}{losses}",
        path.display(),
        selection.len(),
        args.edit.describe_ids(),
        history.base().len(),
        scene.len(),
        args.edit.out.display()
    );
    Ok(())
}

pub fn run_move(args: &MoveArgs) -> anyhow::Result<()> {
    let (path, cloud, selection, names) = args.edit.load()?;
    let transform = args.transform.rigid(&cloud, &selection)?;
    let mut history = EditHistory::new(cloud);
    history.apply(Edit::Transform { selection: selection.clone(), transform })?;
    args.transform.place(&mut history, &selection)?;
    let losses = args.edit.write(history.current(), &names)?;
    println!("{}: moved the {} Gaussians with {}; wrote {}{losses}", path.display(), selection.len(), args.edit.describe_ids(), args.edit.out.display());
    Ok(())
}

pub fn run_recolour(args: &RecolourArgs) -> anyhow::Result<()> {
    let (path, cloud, selection, names) = args.edit.load()?;
    let out = ops::recolour(&cloud, &selection, args.rgb)?;
    let losses = args.edit.write(&out, &names)?;
    let [r, g, b] = args.rgb;
    println!(
        "{}: recoloured the {} Gaussians with {} to ({r}, {g}, {b}); wrote {}{losses}",
        path.display(),
        selection.len(),
        args.edit.describe_ids(),
        args.edit.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argument_parsers() {
        assert_eq!(parse_vec3("1, -2,3.5"), Ok(Vec3::new(1.0, -2.0, 3.5)));
        assert!(parse_vec3("1,2").is_err());
        assert!(parse_vec3("1,x,2").unwrap_err().contains("\"x\""));
        assert!(parse_vec3("1,nan,2").is_err());
        let q = parse_rotation("0,0,2,90").unwrap();
        assert!((q * Vec3::X - Vec3::Y).length() < 1e-6);
        assert!(parse_rotation("0,0,0,90").unwrap_err().contains("zero"));
        assert_eq!(parse_scale("0.5"), Ok(0.5));
        assert!(parse_scale("0").is_err() && parse_scale("-1").is_err() && parse_scale("inf").is_err());
        assert_eq!(parse_colour("1,0.5,0"), Ok([1.0, 0.5, 0.0]));
        assert!(parse_colour("1,2,0").unwrap_err().contains("between 0 and 1"));
    }
}
