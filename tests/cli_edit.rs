//! The real binary's `export` and `paste` on small PLY files written through the library: what
//! is selected, what the copy looks like, and clear errors for bad input. No GPU needed.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use glam::{Quat, Vec3};
use unilift::edit::raycast::{height_range, RaycastOptions};
use unilift::edit::{instance_ids, Selection};
use unilift::model::ply::{read_ply, write_ply, PassthroughProperty, PlyScalar};
use unilift::model::GaussianCloud;
use unilift::scene::MaskLevel;

fn unilift(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_unilift")).args(args).output().expect("run unilift")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("unilift-cli-edit-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

fn ok(out: &Output) -> String {
    let t = text(out);
    assert!(out.status.success(), "unilift failed:\n{t}");
    t
}

/// Fails cleanly (no panic) and says `needles` on stderr.
fn fails_with(out: &Output, needles: &[&str]) -> String {
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "expected failure:\n{}", text(out));
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "expected {n:?} in:\n{err}");
    }
    err
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

const FLOOR: usize = 25;
/// Instance ids of the Gaussians after the floor (id 0): 3 = a box, 7 = a ball, 5 = a lamp.
const OBJECTS: [i32; 9] = [3, 3, 3, 7, 7, 3, 5, 7, 5];
/// Index of the id-3 Gaussian at (1, 0, 0.5) whose band-1 SH is the x-type coefficient only.
const KNOWN: usize = FLOOR;

/// A degree-1 scene: a floor of flat discs (id 0) at z = 0 and small objects above it, with
/// 16 feature channels, object and coarse ids, and an unknown `confidence` property.
fn scene() -> GaussianCloud {
    let mut c = GaussianCloud { sh_degree: 1, extra_channels: 16, ..Default::default() };
    let mut ids = Vec::new();
    let mut push = |c: &mut GaussianCloud, mean: [f32; 3], scale: [f32; 3], id: i32| {
        let g = c.len();
        c.means.push(mean);
        c.log_scales.push(scale.map(f32::ln));
        // Objects turned a little (the floor stays flat).
        let q = if id == 0 { Quat::IDENTITY } else { Quat::from_rotation_x(0.1 * g as f32) };
        c.rotations.push([q.w, q.x, q.y, q.z]);
        c.opacity_logits.push(2.0 + 0.01 * g as f32);
        c.sh.extend((0..12).map(|k| 0.01 * (g * 12 + k) as f32));
        c.extra.extend((0..16).map(|k| (g * 16 + k) as f32));
        ids.push(id);
    };
    for x in 0..5 {
        for y in 0..5 {
            push(&mut c, [x as f32 - 2.0, y as f32 - 2.0, 0.0], [0.6, 0.6, 0.01], 0);
        }
    }
    for (j, &id) in OBJECTS.iter().enumerate() {
        let mean = if j == 0 { [1.0, 0.0, 0.5] } else { [0.3 * j as f32 - 1.0, 0.2 * j as f32 - 0.5, 0.4 + 0.05 * j as f32] };
        push(&mut c, mean, [0.1, 0.05, 0.08], id);
    }
    // The known Gaussian: unrotated, SH band 1 = x-type only (red 1, green -0.5).
    c.rotations[KNOWN] = [1.0, 0.0, 0.0, 0.0];
    c.sh[KNOWN * 12 + 3..KNOWN * 12 + 12].fill(0.0);
    c.sh[KNOWN * 12 + 9] = 1.0;
    c.sh[KNOWN * 12 + 10] = -0.5;
    let n = c.len();
    let int_prop = |name: &str, v: &dyn Fn(i32) -> i32| PassthroughProperty {
        name: name.into(),
        scalar: PlyScalar::I32,
        data: ids.iter().flat_map(|&id| v(id).to_le_bytes()).collect(),
    };
    c.passthrough = vec![
        int_prop("instance_id", &|id| id),
        int_prop("instance_id_coarse", &|id| if id == 0 { 0 } else { 1 }),
        PassthroughProperty { name: "confidence".into(), scalar: PlyScalar::F32, data: (0..n).flat_map(|g| (g as f32 * 0.5).to_le_bytes()).collect() },
    ];
    c.validate().unwrap();
    c
}

fn write_scene(dir: &Path) -> (PathBuf, GaussianCloud) {
    let path = dir.join("scene.ply");
    let cloud = scene();
    write_ply(&path, &cloud).unwrap();
    (path, cloud)
}

fn ids(cloud: &GaussianCloud) -> Vec<u32> {
    instance_ids(cloud, MaskLevel::Object).expect("instance ids")
}

fn count(cloud: &GaussianCloud, wanted: &[u32]) -> usize {
    ids(cloud).iter().filter(|i| wanted.contains(i)).count()
}

#[test]
fn export_ids_keeps_exactly_those_gaussians_and_invert_the_rest() {
    let dir = temp_dir("export");
    let (input, cloud) = write_scene(&dir);
    let out = dir.join("sub/chair.ply");
    let t = ok(&unilift(&["export", &s(&input), "--ids", "3,7", "--out", &s(&out)]));
    assert!(t.contains("7 of 34 Gaussians") && t.contains("wrote 7 Gaussians"), "{t}");
    let got = read_ply(&out).unwrap();
    let want = cloud.gather(Selection::by_ids(&cloud, MaskLevel::Object, &[3, 7]).unwrap().indices());
    // Everything travels with the Gaussians: SH, features, both id levels, the unknown property.
    assert_eq!(got, want);
    assert!(ids(&got).iter().all(|i| [3, 7].contains(i)));
    assert!(!dir.join("sub/chair.ply.tmp").exists());

    let rest = dir.join("rest.ply");
    let t = ok(&unilift(&["export", &s(&input), "--ids", "3,7", "--invert", "--out", &s(&rest)]));
    assert!(t.contains("wrote 27 Gaussians"), "{t}");
    let got = read_ply(&rest).unwrap();
    assert_eq!(got.len(), cloud.len() - 7);
    assert_eq!(count(&got, &[3, 7]), 0);
    assert_eq!(count(&got, &[0]), FLOOR);
    assert_eq!(count(&got, &[5]), 2);

    // The coarse level selects differently (id 1 = every object).
    let coarse = dir.join("coarse.ply");
    ok(&unilift(&["export", &s(&input), "--ids", "1", "--level", "coarse", "--out", &s(&coarse)]));
    assert_eq!(read_ply(&coarse).unwrap().len(), OBJECTS.len());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn clean_export_has_only_standard_properties_and_loads() {
    let dir = temp_dir("clean");
    let (input, cloud) = write_scene(&dir);
    let out = dir.join("plain.ply");
    ok(&unilift(&["export", &s(&input), "--clean", "--out", &s(&out)]));
    let bytes = std::fs::read(&out).unwrap();
    let header_end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap();
    let header = String::from_utf8_lossy(&bytes[..header_end]);
    for gone in ["obj_dc", "instance_id", "confidence"] {
        assert!(!header.contains(gone), "{gone} in clean header:\n{header}");
    }
    // x y z, normals, 3 DC + 9 rest, opacity, 3 scales, 4 rotations.
    assert_eq!(header.matches("property float").count(), 26, "{header}");
    assert_eq!(header.matches("property").count(), 26, "{header}");
    let got = read_ply(&out).unwrap();
    assert_eq!(got.len(), cloud.len());
    assert_eq!((got.extra_channels, got.passthrough.len()), (0, 0));
    assert_eq!((&got.means, &got.sh), (&cloud.means, &cloud.sh));
    // Clean and a selection together.
    let lamp = dir.join("lamp.ply");
    ok(&unilift(&["export", &s(&input), "--ids", "5", "--clean", "--out", &s(&lamp)]));
    let got = read_ply(&lamp).unwrap();
    assert_eq!((got.len(), got.passthrough.len()), (2, 0));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn run_folder_input_and_reimport_of_an_export() {
    let dir = temp_dir("reimport");
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    write_ply(&run.join("point_cloud.ply"), &scene()).unwrap();
    let first = dir.join("first.ply");
    ok(&unilift(&["export", &s(&run), "--ids", "5,7", "--out", &s(&first)]));
    // The export keeps its ids, so it can be exported from again.
    let second = dir.join("second.ply");
    let t = ok(&unilift(&["export", &s(&first), "--ids", "7", "--out", &s(&second)]));
    assert!(t.contains("3 of 5 Gaussians"), "{t}");
    assert_eq!(read_ply(&second).unwrap().len(), 3);
    // Object names saved with a model go with its exports, but not into a clean one.
    let names: unilift::edit::names::ObjectNames = [((MaskLevel::Object, 7), "chair".to_string())].into();
    unilift::edit::names::write_names(&run, &names).unwrap();
    let named = dir.join("named.ply");
    ok(&unilift(&["export", &s(&run), "--ids", "7", "--out", &s(&named)]));
    assert_eq!(unilift::edit::names::read_names(&named).unwrap(), names);
    // An export without object 7 does not name it.
    let rest = dir.join("rest.ply");
    ok(&unilift(&["export", &s(&run), "--ids", "7", "--invert", "--out", &s(&rest)]));
    assert!(unilift::edit::names::read_names(&rest).unwrap().is_empty());
    // A clean export over it leaves no stale names behind.
    ok(&unilift(&["export", &s(&run), "--clean", "--out", &s(&named)]));
    assert!(!unilift::edit::names::names_path(&named).exists());
    // Overwriting the input takes --overwrite (then it is safe: read fully, written atomically);
    // a run's model is never replaced by an edit.
    fails_with(&unilift(&["export", &s(&first), "--ids", "5", "--out", &s(&first)]), &["first.ply", "--out is the input model", "--overwrite"]);
    ok(&unilift(&["export", &s(&first), "--ids", "5", "--out", &s(&first), "--overwrite"]));
    assert_eq!(read_ply(&first).unwrap().len(), 2);
    let model = run.join("point_cloud.ply");
    let before = std::fs::read(&model).unwrap();
    fails_with(&unilift(&["export", &s(&run), "--ids", "5", "--out", &s(&model), "--overwrite"]), &["point_cloud.ply", "the model of the run"]);
    assert_eq!(std::fs::read(&model).unwrap(), before);
    // Neither when the run's model is named as a file, nor when another model would go there.
    if !run.join("checkpoint.bin").exists() {
        std::fs::write(run.join("checkpoint.bin"), b"a run's checkpoint").unwrap();
    }
    fails_with(&unilift(&["export", &s(&model), "--ids", "5", "--out", &s(&model), "--overwrite"]), &["the model of the run"]);
    fails_with(&unilift(&["export", &s(&first), "--out", &s(&model)]), &["the model of the run"]);
    fails_with(&unilift(&["recolour", &s(&first), "--ids", "5", "--rgb", "1,0,0", "--out", &s(&model), "--overwrite"]), &["the model of the run"]);
    assert_eq!(std::fs::read(&model).unwrap(), before);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn spz_sog_and_splat_exports_reimport_and_leave_a_ply_s_names_alone() {
    let dir = temp_dir("formats");
    let (input, cloud) = write_scene(&dir);
    let names: unilift::edit::names::ObjectNames = [((MaskLevel::Object, 7), "ball".to_string())].into();
    let scene_ply = dir.join("copy.ply");
    ok(&unilift(&["export", &s(&input), "--out", &s(&scene_ply)]));
    unilift::edit::names::write_names(&scene_ply, &names).unwrap();
    let n7 = count(&cloud, &[7]);
    for name in ["copy.spz", "copy.sog", "copy.splat"] {
        let out = dir.join(name);
        let t = ok(&unilift(&["export", &s(&input), "--ids", "7", "--out", &s(&out)]));
        assert!(t.contains("without features or instance ids"), "{t}");
        // copy.names.json belongs to copy.ply beside it.
        assert_eq!(unilift::edit::names::read_names(&scene_ply).unwrap(), names, "{name} touched the PLY's names");
        // Read back through the binary: an SPZ, SOG or .splat input exports to PLY again.
        let back = dir.join(format!("{name}.ply"));
        ok(&unilift(&["export", &s(&out), "--out", &s(&back)]));
        let got = read_ply(&back).unwrap();
        assert_eq!(got.len(), n7, "{name}");
        assert_eq!((got.extra_channels, got.passthrough.len()), (0, 0), "{name}");
        let first = (0..cloud.len()).find(|&i| ids(&cloud)[i] == 7).unwrap();
        // SOG stores the Gaussians in Morton order: the first is somewhere in the file.
        let b = Vec3::from(cloud.means[first]);
        let nearest = got.means.iter().map(|&m| (Vec3::from(m) - b).length()).fold(f32::INFINITY, f32::min);
        assert!(nearest < 1e-3, "{name}: nothing within {nearest} of {b}");
        assert_eq!(got.sh_degree, if name.ends_with("splat") { 0 } else { 1 }, "{name}");
    }
    // A broken names file stops only outputs that would carry the names (a PLY).
    std::fs::write(unilift::edit::names::names_path(&scene_ply), b"{ broken").unwrap();
    ok(&unilift(&["export", &s(&scene_ply), "--out", &s(&dir.join("named.spz"))]));
    fails_with(&unilift(&["export", &s(&scene_ply), "--out", &s(&dir.join("named.ply"))]), &["copy.names.json"]);
    fails_with(&unilift(&["recolour", &s(&scene_ply), "--ids", "7", "--rgb", "0,0,1", "--out", &s(&dir.join("named.ply"))]), &["copy.names.json"]);
    assert!(!dir.join("named.ply").exists());
    // A damaged file is an error naming it.
    let bad = dir.join("bad.spz");
    std::fs::write(&bad, b"not an spz").unwrap();
    fails_with(&unilift(&["export", &s(&bad), "--out", &s(&dir.join("x.ply"))]), &["bad.spz", "gzip"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn recolour_changes_only_those_instances_colour() {
    let dir = temp_dir("recolour");
    let (input, cloud) = write_scene(&dir);
    let out = dir.join("red.ply");
    let t = ok(&unilift(&["recolour", &s(&input), "--ids", "7", "--rgb", "0.8,0.1,0.1", "--out", &s(&out)]));
    assert!(t.contains(&format!("recoloured the {} Gaussians", count(&cloud, &[7]))), "{t}");
    let got = read_ply(&out).unwrap();
    assert_eq!(got.len(), cloud.len());
    let k = cloud.sh_per_gaussian();
    let balls: Vec<usize> = (0..cloud.len()).filter(|&i| ids(&cloud)[i] == 7).collect();
    for ch in 0..3 {
        let mean = balls.iter().map(|&i| (0.5 + 0.2820948 * got.sh[i * k + ch]).clamp(0.0, 1.0)).sum::<f32>() / balls.len() as f32;
        assert!((mean - [0.8, 0.1, 0.1][ch]).abs() < 0.01, "channel {ch}: {mean}");
    }
    for i in (0..cloud.len()).filter(|i| !balls.contains(i)) {
        assert_eq!(got.sh[i * k..(i + 1) * k], cloud.sh[i * k..(i + 1) * k], "Gaussian {i} is not a ball");
    }
    assert_eq!((got.means.clone(), got.extra.clone(), ids(&got)), (cloud.means.clone(), cloud.extra.clone(), ids(&cloud)));
    fails_with(&unilift(&["recolour", &s(&input), "--ids", "7", "--rgb", "2,0,0", "--out", &s(&out)]), &["between 0 and 1"]);
    fails_with(&unilift(&["recolour", &s(&input), "--ids", "42", "--rgb", "1,0,0", "--out", &s(&out)]), &["42"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn each_object_export_writes_one_file_per_id() {
    let dir = temp_dir("each");
    let (input, cloud) = write_scene(&dir);
    let names: unilift::edit::names::ObjectNames = [((MaskLevel::Object, 7), "ball".to_string()), ((MaskLevel::Object, 3), "box".to_string())].into();
    unilift::edit::names::write_names(&input, &names).unwrap();
    let template = dir.join("parts").join("obj.ply");
    let t = ok(&unilift(&["export", &s(&input), "--each-object", "--out", &s(&template)]));
    assert!(t.contains("wrote 4 objects"), "{t}");
    let mut total = 0;
    for id in [0u32, 3, 5, 7] {
        let file = dir.join("parts").join(format!("obj_{id}.ply"));
        let got = read_ply(&file).unwrap();
        assert_eq!(got.len(), count(&cloud, &[id]), "object {id}");
        assert!(ids(&got).iter().all(|&i| i == id), "object {id} holds only its own Gaussians");
        total += got.len();
        // Each PLY carries its own object's name, nothing else.
        let own = unilift::edit::names::read_names(&file).unwrap();
        assert_eq!(own.values().collect::<Vec<_>>(), names.get(&(MaskLevel::Object, id)).into_iter().collect::<Vec<_>>(), "object {id}");
    }
    assert_eq!(total, cloud.len());
    // Some ids, as SPZ.
    let t = ok(&unilift(&["export", &s(&input), "--each-object", "--ids", "3,7", "--out", &s(&dir.join("spz").join("o.spz"))]));
    assert!(t.contains("wrote 2 objects") && t.contains("\"ball\""), "{t}");
    assert!(dir.join("spz/o_3.spz").exists() && dir.join("spz/o_7.spz").exists() && !dir.join("spz/o_5.spz").exists());
    fails_with(&unilift(&["export", &s(&input), "--each-object", "--ids", "9", "--out", &s(&template)]), &["9"]);
    // An existing folder as --out: the files go into it.
    let t = ok(&unilift(&["export", &s(&input), "--each-object", "--ids", "5", "--out", &s(&dir.join("parts"))]));
    assert!(t.contains("wrote 1 object") && dir.join("parts/object_5.ply").exists() && !dir.join("parts_5.ply").exists(), "{t}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn drop_strays_leaves_an_object_s_far_gaussians_out_of_its_export_and_its_move() {
    let dir = temp_dir("strays");
    // Object 4: a 10 × 10 grid of centres in the unit square, and three of its Gaussians
    // strayed across the room; the floor (id 0) is the scene's first 25 Gaussians.
    let scene = scene();
    let first = scene.len();
    let copies: Vec<usize> = (0..first).chain(std::iter::repeat_n(KNOWN, 103)).collect();
    let mut cloud = scene.gather(&copies);
    for i in 0..103 {
        cloud.means[first + i] = match i {
            100 => [6.0, 6.0, 1.0],
            101 => [-6.0, 5.0, 2.0],
            102 => [0.0, -7.0, 0.5],
            _ => [(i % 10) as f32 / 9.0, (i / 10) as f32 / 9.0, 1.0],
        };
        let id = &mut cloud.passthrough.iter_mut().find(|p| p.name == "instance_id").unwrap().data;
        id[(first + i) * 4..(first + i + 1) * 4].copy_from_slice(&4i32.to_le_bytes());
    }
    let input = dir.join("scene.ply");
    write_ply(&input, &cloud).unwrap();

    let out = dir.join("object.ply");
    let t = ok(&unilift(&["export", &s(&input), "--ids", "4", "--drop-strays", "--out", &s(&out)]));
    assert!(t.contains("3 of 103 Gaussians are strays") && t.contains("wrote 100 Gaussians"), "{t}");
    let got = read_ply(&out).unwrap();
    assert!(got.means.iter().all(|m| m[0] <= 1.0 && m[1] >= 0.0 && m[1] <= 1.0), "a stray was exported");
    // Without the flag the strays go along.
    let t = ok(&unilift(&["export", &s(&input), "--ids", "4", "--out", &s(&out)]));
    assert!(t.contains("wrote 103 Gaussians"), "{t}");

    // Moving the object without its strays leaves them where they were.
    let moved = dir.join("moved.ply");
    ok(&unilift(&["move", &s(&input), "--ids", "4", "--drop-strays", "--translate", "0,0,1", "--out", &s(&moved)]));
    let got = read_ply(&moved).unwrap();
    for i in first..cloud.len() {
        let lift = if i - first < 100 { 1.0 } else { 0.0 };
        assert!((got.means[i][2] - cloud.means[i][2] - lift).abs() < 1e-5, "Gaussian {i}");
    }
    fails_with(&unilift(&["export", &s(&input), "--ids", "4", "--invert", "--drop-strays", "--out", &s(&out)]), &["cannot be used with"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn move_shifts_only_those_instances_and_can_land_them_on_the_floor() {
    let dir = temp_dir("move");
    let (input, cloud) = write_scene(&dir);
    let out = dir.join("moved.ply");
    let t = ok(&unilift(&["move", &s(&input), "--ids", "7", "--translate", "0,0,1", "--out", &s(&out)]));
    assert!(t.contains(&format!("moved the {} Gaussians", count(&cloud, &[7]))), "{t}");
    let got = read_ply(&out).unwrap();
    assert_eq!((got.len(), ids(&got)), (cloud.len(), ids(&cloud)));
    for i in 0..cloud.len() {
        let lift = if ids(&cloud)[i] == 7 { 1.0 } else { 0.0 };
        let (a, b) = (Vec3::from(got.means[i]), Vec3::from(cloud.means[i]));
        assert!((a - b - Vec3::new(0.0, 0.0, lift)).length() < 1e-5, "Gaussian {i}: {a} vs {b}");
    }
    // Moved over open floor, raised and dropped: the lowest point rests on the discs' tops.
    let placed = dir.join("placed.ply");
    ok(&unilift(&["move", &s(&input), "--ids", "7", "--translate=-1.5,-1.5,2", "--on-surface", "--out", &s(&placed)]));
    let got = read_ply(&placed).unwrap();
    let balls = Selection::from_indices((0..cloud.len()).filter(|&i| ids(&cloud)[i] == 7));
    let (low, _) = height_range(&got, &balls, Vec3::Z, &RaycastOptions::default()).unwrap().unwrap();
    assert!((low - 0.02).abs() < 2e-3, "lowest point at {low}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn paste_appends_a_rotated_copy_with_rotated_sh() {
    let dir = temp_dir("paste");
    let (input, cloud) = write_scene(&dir);
    let out = dir.join("pasted.ply");
    let n3 = count(&cloud, &[3]);
    let t = ok(&unilift(&[
        "paste", &s(&input), "--ids", "3", "--translate", "0,0,1", "--rotate", "0,0,1,90", "--pivot", "0,0,0", "--out", &s(&out),
    ]));
    assert!(t.contains(&format!("{} → {} Gaussians", cloud.len(), cloud.len() + n3)), "{t}");
    let got = read_ply(&out).unwrap();
    assert_eq!(got.len(), cloud.len() + n3);
    assert_eq!(count(&got, &[3]), 2 * n3, "the selected count doubles");
    assert_eq!(got.gather(&(0..cloud.len()).collect::<Vec<_>>()), cloud, "the original scene is untouched");

    // The known Gaussian is the first id-3 Gaussian, so its copy is the first appended one.
    let copy = cloud.len();
    let m = Vec3::from(got.means[copy]);
    assert!((m - Vec3::new(0.0, 1.0, 1.5)).length() < 1e-5, "(1,0,0.5) turned 90° about z and lifted by 1: {m}");
    let q = got.rotations[copy];
    let h = std::f32::consts::FRAC_1_SQRT_2;
    assert!((q[0] - h).abs() < 1e-5 && (q[3] - h).abs() < 1e-5 && q[1].abs() < 1e-6 && q[2].abs() < 1e-6, "{q:?}");
    assert_eq!(got.log_scales[copy], cloud.log_scales[KNOWN]);
    // Band 1 of coefficient-major SH: k = 1 (y-type), 2 (z-type), 3 (x-type), three channels each.
    let sh = &got.sh[copy * 12..copy * 12 + 12];
    assert_eq!(&sh[..3], &cloud.sh[KNOWN * 12..KNOWN * 12 + 3], "DC is rotation invariant");
    let want = [1.0, -0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    for (k, (g, w)) in sh[3..].iter().zip(want).enumerate() {
        assert!((g - w).abs() < 1e-5, "coefficient {} channel {}: {g} vs {w}", k / 3 + 1, k % 3);
    }
    // Features and the unknown property are copied along.
    assert_eq!(got.extra[copy * 16..copy * 16 + 16], cloud.extra[KNOWN * 16..KNOWN * 16 + 16]);
    assert_eq!(got.passthrough[2].value(copy), cloud.passthrough[2].value(KNOWN));

    // Scaling about the default pivot (the centroid) keeps the centroid and shifts log-scales.
    let scaled = dir.join("scaled.ply");
    ok(&unilift(&["paste", &s(&input), "--ids", "5", "--scale", "2", "--translate", "-1,0,0", "--out", &s(&scaled)]));
    let got = read_ply(&scaled).unwrap();
    let lamp: Vec<usize> = (0..cloud.len()).filter(|&i| ids(&cloud)[i] == 5).collect();
    let centroid = |c: &GaussianCloud, idx: &[usize]| idx.iter().map(|&i| Vec3::from(c.means[i])).sum::<Vec3>() / idx.len() as f32;
    let copies = [cloud.len(), cloud.len() + 1];
    assert!((centroid(&got, &copies) - centroid(&cloud, &lamp) - Vec3::new(-1.0, 0.0, 0.0)).length() < 1e-5);
    assert!((got.log_scales[copies[0]][0] - cloud.log_scales[lamp[0]][0] - 2f32.ln()).abs() < 1e-6);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn paste_on_surface_rests_the_copy_on_the_floor() {
    let dir = temp_dir("surface");
    let (input, cloud) = write_scene(&dir);
    let out = dir.join("placed.ply");
    let t = ok(&unilift(&["paste", &s(&input), "--ids", "7", "--translate=-1.5,-1.5,2", "--on-surface", "--out", &s(&out)]));
    assert!(t.contains("placed on Gaussian"), "{t}");
    let got = read_ply(&out).unwrap();
    let copies = Selection::range(cloud.len(), got.len());
    let (low, _) = height_range(&got, &copies, Vec3::Z, &RaycastOptions::default()).unwrap().unwrap();
    // The floor discs' tops are at 2σ = 0.02 (a little lower away from a disc's centre).
    assert!((low - 0.02).abs() < 2e-3, "lowest point at {low}: {t}");
    // Off the floor there is nothing to land on.
    let err = fails_with(
        &unilift(&["paste", &s(&input), "--ids", "7", "--translate", "50,0,0", "--on-surface", "--out", &s(&dir.join("x.ply"))]),
        &["--on-surface", "no surface below"],
    );
    assert!(!dir.join("x.ply").exists(), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_gives_clear_errors() {
    let dir = temp_dir("errors");
    let (input, _) = write_scene(&dir);
    let out = s(&dir.join("out.ply"));
    let input_s = s(&input);

    let corrupt = dir.join("corrupt.ply");
    let mut bytes = std::fs::read(&input).unwrap();
    bytes.truncate(bytes.len() - 10);
    std::fs::write(&corrupt, &bytes).unwrap();
    fails_with(&unilift(&["export", &s(&corrupt), "--out", &out]), &["corrupt.ply", "file too short"]);
    fails_with(&unilift(&["paste", &s(&corrupt), "--ids", "3", "--out", &out]), &["corrupt.ply"]);
    fails_with(&unilift(&["export", &s(&dir.join("missing")), "--out", &out]), &["missing", "no such model"]);
    // The extension picks the format: an unknown one is not quietly written as a PLY.
    fails_with(&unilift(&["export", &s(&input), "--out", &s(&dir.join("out.txt"))]), &["out.txt", ".ply, .spz, .sog or .splat"]);
    assert!(!dir.join("out.txt").exists());
    // ... the same rule when reading: a PLY named .obj is not read as a model ...
    std::fs::copy(&input, dir.join("mesh.obj")).unwrap();
    fails_with(&unilift(&["export", &s(&dir.join("mesh.obj")), "--out", &out]), &["mesh.obj", ".obj is not a model format this reads"]);
    // ... and no extension is a PLY, both ways.
    let bare = dir.join("bare");
    ok(&unilift(&["export", &s(&input), "--ids", "3", "--out", &s(&bare)]));
    ok(&unilift(&["export", &s(&bare), "--out", &s(&dir.join("from-bare.ply"))]));
    assert_eq!(read_ply(&dir.join("from-bare.ply")).unwrap().len(), 4);
    // An edit never writes over the model it read (the command's result would be all that is left).
    let before = std::fs::read(&input).unwrap();
    for args in [
        vec!["export", &input_s, "--ids", "3", "--out", &input_s],
        vec!["move", &input_s, "--ids", "3", "--translate", "0.1,0,0", "--out", &input_s],
        vec!["paste", &input_s, "--ids", "3", "--out", &input_s],
        vec!["recolour", &input_s, "--ids", "3", "--rgb", "0,0,1", "--out", &input_s],
    ] {
        fails_with(&unilift(&args), &["scene.ply", "--out is the input model", "--overwrite"]);
    }
    assert_eq!(std::fs::read(&input).unwrap(), before, "the input is as it was");
    // NaN in a model file is named, not carried into every edit.
    let nan_path = dir.join("nan.ply");
    std::fs::write(&nan_path, with_vertex_float(&std::fs::read(&input).unwrap(), 2, "y", f32::NAN)).unwrap();
    fails_with(&unilift(&["move", &s(&nan_path), "--ids", "3", "--translate", "0.1,0,0", "--out", &out]), &["nan.ply", "vertex 2: y is not a finite number"]);

    // Unknown ids: the error lists what the file has.
    fails_with(&unilift(&["export", &s(&input), "--ids", "3,42", "--out", &out]), &["scene.ply", "42", "available ids: 0 (25 Gaussians), 3 (4 Gaussians), 5 (2 Gaussians), 7 (3 Gaussians)", "object-level"]);
    fails_with(&unilift(&["paste", &s(&input), "--ids", "8", "--out", &out]), &["scene.ply", "8", "available ids"]);
    // A level the file has no ids for.
    fails_with(&unilift(&["export", &s(&input), "--ids", "1", "--level", "fine", "--out", &out]), &["scene.ply", "instance_id_fine", "levels present: object, coarse"]);
    // Ids on a file without any.
    let plain = dir.join("plain.ply");
    ok(&unilift(&["export", &s(&input), "--clean", "--out", &s(&plain)]));
    fails_with(&unilift(&["export", &s(&plain), "--ids", "3", "--out", &out]), &["plain.ply", "no instance_id property"]);
    assert!(!dir.join("out.ply").exists());

    // Malformed numbers are clap errors (exit code 2) naming the flag.
    for (args, flag) in [
        (vec!["export", "x.ply", "--ids", "3,a", "--out", "o.ply"], "--ids"),
        (vec!["paste", "x.ply", "--ids", "3", "--translate", "1,2", "--out", "o.ply"], "--translate"),
        (vec!["paste", "x.ply", "--ids", "3", "--rotate", "0,0,0,90", "--out", "o.ply"], "--rotate"),
        (vec!["paste", "x.ply", "--ids", "3", "--scale", "-2", "--out", "o.ply"], "--scale"),
        (vec!["export", "x.ply", "--invert", "--out", "o.ply"], "--ids"),
        (vec!["paste", "x.ply", "--out", "o.ply"], "--ids"),
    ] {
        let o = unilift(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o));
        fails_with(&o, &[flag]);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A binary little-endian PLY (4-byte properties only, as `write_ply` writes them) with property
/// `name` of `vertex` set to `value`: a file no writer of ours would produce.
fn with_vertex_float(ply: &[u8], vertex: usize, name: &str, value: f32) -> Vec<u8> {
    let end = b"end_header\n";
    let header_len = ply.windows(end.len()).position(|w| w == end).unwrap() + end.len();
    let header = std::str::from_utf8(&ply[..header_len]).unwrap();
    let properties: Vec<&str> = header.lines().filter_map(|l| l.strip_prefix("property ")).map(|p| p.split_whitespace().last().unwrap()).collect();
    let at = header_len + 4 * (vertex * properties.len() + properties.iter().position(|p| *p == name).unwrap());
    let mut out = ply.to_vec();
    out[at..at + 4].copy_from_slice(&value.to_le_bytes());
    out
}
