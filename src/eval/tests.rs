//! Metric tests on hand-computed cases, and `evaluate` on scene folders.

use std::path::{Path, PathBuf};

use super::segmentation::*;
use super::*;

const EPS: f64 = 1e-9;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-6
}

/// A w×h frame of background 0 with rectangles (id, x0, y0, x1, y1), later ones on top.
fn frame(w: u32, h: u32, rects: &[(u32, u32, u32, u32, u32)]) -> IdMap {
    let mut ids = vec![0u32; (w * h) as usize];
    for &(id, x0, y0, x1, y1) in rects {
        for y in y0..y1 {
            for x in x0..x1 {
                ids[(y * w + x) as usize] = id;
            }
        }
    }
    IdMap::new(w, h, ids)
}

fn relabel(m: &IdMap, f: impl Fn(u32) -> u32) -> IdMap {
    IdMap::new(m.width, m.height, m.ids.iter().map(|&v| f(v)).collect())
}

/// Two 20×20 frames, objects 1 and 2 of 80 pixels each, background 240.
fn two_objects() -> Vec<IdMap> {
    let f = frame(20, 20, &[(1, 0, 0, 10, 8), (2, 10, 12, 20, 20)]);
    vec![f.clone(), f]
}

#[test]
fn perfect_prediction_scores_one() {
    let gt = vec![
        frame(20, 20, &[(1, 0, 0, 10, 8), (2, 10, 12, 20, 20), (3, 12, 0, 20, 9)]),
        frame(20, 20, &[(1, 2, 2, 12, 10), (2, 10, 12, 20, 20)]),
        frame(20, 20, &[(3, 0, 0, 9, 9), (1, 9, 9, 20, 20)]),
    ];
    // Any consistent renaming is perfect (0 is an ordinary id on the prediction side).
    let pred: Vec<IdMap> = gt.iter().map(|m| relabel(m, |v| [7, 0, 300, 12][v as usize])).collect();
    let r = replica(&gt, &pred);
    assert!(close(r.miou, 1.0) && close(r.precision, 1.0) && close(r.recall, 1.0) && close(r.f_score, 1.0), "{r:?}");
    assert_eq!((r.gt_ids, r.pred_ids, r.matches), (4, 4, 4));
    let p = panoptic(&gt, &pred);
    assert!(close(p.pq, 1.0) && close(p.sq, 1.0) && close(p.rq, 1.0), "{p:?}");
    assert_eq!(p.background_pred_id, Some(7));
    let l = lerf(&gt, &pred);
    assert_eq!(l.prompts, 3);
    assert!(close(l.miou.unwrap(), 1.0) && close(l.mbiou.unwrap(), 1.0), "{l:?}");
}

#[test]
fn per_view_relabelling_keeps_frame_iou_but_loses_scene_consistency() {
    let gt = two_objects();
    // The background keeps its id; the objects swap ids in the second view.
    let pred = vec![relabel(&gt[0], |v| [10, 11, 12][v as usize]), relabel(&gt[1], |v| [10, 12, 11][v as usize])];
    for k in 0..2 {
        let one = replica(&gt[k..k + 1], &pred[k..k + 1]);
        assert!(close(one.miou, 1.0), "frame {k}: {one:?}");
        assert!(close(panoptic(&gt[k..k + 1], &pred[k..k + 1]).pq, 1.0));
    }
    // All frames together: objects' IoU 1/3 (20 of 60 pixels in the concatenation): no thing matches.
    let p = panoptic(&gt, &pred);
    assert!(close(p.pq, 0.5) && close(p.sq, 0.5) && close(p.rq, 0.5), "{p:?}");
    let things = p.things.unwrap();
    assert_eq!((things.tp, things.fp, things.fn_), (0, 2, 2));
    assert_eq!(p.stuff.unwrap().tp, 1);
    // Frame-averaged IoU matrix: 1 for the background, 0.5 for every object pair.
    let r = replica(&gt, &pred);
    assert!(close(r.miou, 2.0 / 3.0) && close(r.precision, 1.0 / 3.0) && close(r.recall, 1.0 / 3.0) && close(r.f_score, 1.0 / 3.0), "{r:?}");
    // The prompt view's selection points at the other object in the second view.
    let l = lerf(&gt, &pred);
    assert_eq!(l.prompts, 2);
    assert!(l.miou.unwrap() < EPS && l.mbiou.unwrap() < EPS, "{l:?}");
}

#[test]
fn over_segmentation() {
    // One 10×10 object split into two 5×10 halves.
    let g = frame(20, 20, &[(1, 0, 0, 10, 10)]);
    let p = frame(20, 20, &[(5, 0, 0, 5, 10), (6, 5, 0, 10, 10)]);
    let (gt, pred) = (vec![g.clone(), g], vec![p.clone(), p]);
    let r = replica(&gt, &pred);
    assert!(close(r.miou, 0.75) && close(r.precision, 1.0 / 3.0) && close(r.recall, 0.5) && close(r.f_score, 0.4), "{r:?}");
    let q = panoptic(&gt, &pred);
    assert!(close(q.pq, 0.5) && close(q.sq, 0.5) && close(q.rq, 0.5), "{q:?}");
    let t = q.things.unwrap();
    assert_eq!((t.tp, t.fp, t.fn_), (0, 2, 1));
    // Both halves lie inside the prompt: LERF-style selection recovers the whole object.
    let l = lerf(&gt, &pred);
    assert!(close(l.miou.unwrap(), 1.0) && close(l.mbiou.unwrap(), 1.0), "{l:?}");
    assert_eq!(l.objects[0].selected_ids, 2);
}

#[test]
fn under_segmentation() {
    // Two 10×8 objects side by side predicted as one.
    let g = frame(20, 20, &[(1, 0, 0, 10, 8), (2, 10, 0, 20, 8)]);
    let p = frame(20, 20, &[(7, 0, 0, 20, 8)]);
    let (gt, pred) = (vec![g.clone(), g], vec![p.clone(), p]);
    let r = replica(&gt, &pred);
    assert!(close(r.miou, 0.5) && close(r.precision, 0.5) && close(r.recall, 1.0 / 3.0) && close(r.f_score, 0.4), "{r:?}");
    let q = panoptic(&gt, &pred);
    assert!(close(q.pq, 0.5) && close(q.rq, 0.5), "{q:?}");
    let t = q.things.unwrap();
    assert_eq!((t.tp, t.fp, t.fn_), (0, 1, 2));
    // The merged id is only half inside either prompt: nothing is selected.
    let l = lerf(&gt, &pred);
    assert_eq!(l.objects.iter().map(|o| o.selected_ids).collect::<Vec<_>>(), [0, 0]);
    assert!(l.miou.unwrap() < EPS && l.mbiou.unwrap() < EPS);
}

#[test]
fn empty_prediction() {
    let g = frame(20, 20, &[(1, 0, 0, 10, 10)]);
    let p = frame(20, 20, &[]);
    let (gt, pred) = (vec![g.clone(), g], vec![p.clone(), p]);
    let r = replica(&gt, &pred);
    // Background IoU 300/400; the object gets a padding column.
    assert!(close(r.miou, 0.375) && close(r.precision, 1.0) && close(r.recall, 0.5) && close(r.f_score, 2.0 / 3.0), "{r:?}");
    let q = panoptic(&gt, &pred);
    let (s, t) = (q.stuff.clone().unwrap(), q.things.clone().unwrap());
    assert!(close(s.pq, 0.75) && close(s.rq, 1.0) && t.pq < EPS && (t.tp, t.fp, t.fn_) == (0, 0, 1), "{q:?}");
    assert!(close(q.pq, 0.375) && close(q.sq, 0.375) && close(q.rq, 0.5), "{q:?}");
    let l = lerf(&gt, &pred);
    assert!(l.miou.unwrap() < EPS);
}

#[test]
fn more_predicted_ids_than_gt() {
    // Perfect, plus two 2×2 specks cut out of the background.
    let g = frame(20, 20, &[(1, 0, 0, 10, 10)]);
    let p = frame(20, 20, &[(1, 0, 0, 10, 10), (8, 14, 14, 16, 16), (9, 17, 2, 19, 4)]);
    let (gt, pred) = (vec![g.clone(), g], vec![p.clone(), p]);
    let r = replica(&gt, &pred);
    let bg = 292.0 / 300.0;
    assert!(close(r.miou, (bg + 1.0) / 2.0) && close(r.precision, 0.5) && close(r.recall, 1.0) && close(r.f_score, 2.0 / 3.0), "{r:?}");
    assert_eq!((r.gt_ids, r.pred_ids), (2, 4));
    let q = panoptic(&gt, &pred);
    assert!(close(q.pq, (bg + 0.5) / 2.0) && close(q.sq, (bg + 1.0) / 2.0) && close(q.rq, 0.75), "{q:?}");
    assert_eq!(q.things.unwrap().fp, 2);
    assert!(close(lerf(&gt, &pred).miou.unwrap(), 1.0));
}

#[test]
fn tiny_classes_are_dropped_as_non_robust() {
    // The only object covers 1 of 400 pixels (< 0.5 %): the thing class is dropped.
    let g = frame(20, 20, &[(1, 3, 3, 4, 4)]);
    let q = panoptic(std::slice::from_ref(&g), std::slice::from_ref(&g));
    assert!(q.things.is_none() && close(q.pq, 1.0), "{q:?}");
    let q = panoptic(std::slice::from_ref(&g), &[frame(20, 20, &[])]);
    assert!(q.things.is_none() && close(q.pq, 1.0), "{q:?}");
}

#[test]
fn lerf_prompt_rules() {
    // Object 1 has 49 pixels in the first view: not a prompt. Object 2 is scored only in views
    // where it has at least 50 pixels.
    let first = frame(20, 20, &[(1, 0, 0, 7, 7), (2, 10, 10, 20, 20)]);
    let tiny2 = frame(20, 20, &[(1, 0, 0, 10, 10), (2, 18, 18, 20, 20)]);
    let big2 = frame(20, 20, &[(2, 0, 10, 10, 20)]);
    let gt = vec![first, tiny2, big2];
    let l = lerf(&gt, &gt);
    assert_eq!(l.prompts, 1);
    assert_eq!((l.objects[0].gt_id, l.objects[0].views), (2, 1));
    // Selection is by intersection over the predicted id's own area > 0.7: an id 3/4 inside is
    // taken, one 1/2 inside is not.
    let g = frame(20, 20, &[(1, 0, 0, 10, 10)]);
    let three_quarters = frame(20, 20, &[(4, 0, 0, 10, 10), (4, 10, 0, 12, 10), (4, 10, 10, 12, 15)]); // 100 in, 30 out
    let l = lerf(&[g.clone(), g.clone()], &[three_quarters.clone(), three_quarters]);
    assert_eq!(l.objects[0].selected_ids, 1);
    let half = frame(20, 20, &[(4, 0, 0, 20, 10)]);
    let l = lerf(&[g.clone(), g], &[half.clone(), half]);
    assert_eq!(l.objects[0].selected_ids, 0);
}

/// Erosion by a 3×3 square `d` times, zero outside, the way cv2 does it on a 1-pixel zero border.
fn naive_boundary(m: &[bool], w: usize, h: usize, d: usize) -> Vec<bool> {
    let mut cur = m.to_vec();
    for _ in 0..d {
        let mut next = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut all = true;
                for dy in -1i32..=1 {
                    for dx in -1i32..=1 {
                        let (sx, sy) = (x as i32 + dx, y as i32 + dy);
                        all &= sx >= 0 && sy >= 0 && (sx as usize) < w && (sy as usize) < h && cur[sy as usize * w + sx as usize];
                    }
                }
                next[y * w + x] = all;
            }
        }
        cur = next;
    }
    m.iter().zip(&cur).map(|(&a, &b)| a && !b).collect()
}

#[test]
fn boundary_matches_iterated_erosion() {
    // d = round(0.02 · diagonal): 1 for 20×20, 2 for 100×60, 3 for 160×120.
    for (w, h, d) in [(20usize, 20usize, 1usize), (100, 60, 2), (160, 120, 4)] {
        assert_eq!(((0.02 * ((w * w + h * h) as f64).sqrt()).round() as usize).max(1), d);
        let m: Vec<bool> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                ((x - 0.3 * w as f32).powi(2) + (y - 0.5 * h as f32).powi(2)).sqrt() < 0.35 * h as f32 || (x > 0.7 * w as f32 && y < 0.4 * h as f32)
            })
            .collect();
        assert_eq!(mask_boundary(&m, w, h), naive_boundary(&m, w, h, d), "{w}×{h}");
    }
    // A full image: the border ring only (the image border counts as boundary).
    let full = vec![true; 100];
    assert_eq!(mask_boundary(&full, 10, 10).iter().filter(|&&b| b).count(), 36);
    assert!(close(boundary_iou(&full, &full, 10, 10), 1.0));
    assert!(boundary_iou(&full, &[false; 100], 10, 10) < EPS);
}

// ---------------------------------------------------------------------------------------------
// Folders

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("unilift-eval-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn save16(path: &Path, m: &IdMap) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let buf = ::image::ImageBuffer::<::image::Luma<u16>, Vec<u16>>::from_raw(m.width, m.height, m.ids.iter().map(|&v| v as u16).collect()).unwrap();
    buf.save(path).unwrap();
}

fn save8(path: &Path, m: &IdMap) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    ::image::GrayImage::from_raw(m.width, m.height, m.ids.iter().map(|&v| v as u8).collect()).unwrap().save(path).unwrap();
}

/// A scene with views a, b (train) and c, d (test), ground truth and photos.
fn small_scene(name: &str) -> PathBuf {
    let root = temp_dir(name);
    crate::scene::split::write_splits(&root.join("splits.json"), &["a".into(), "b".into()], &["c".into(), "d".into()]).unwrap();
    for (k, s) in ["a", "b", "c", "d"].iter().enumerate() {
        save16(&root.join(format!("gt_instance/{s}.png")), &frame(20, 20, &[(1, k as u32, 0, 10, 10), (300, 12, 12, 20, 20)]));
        let photo = ::image::RgbImage::from_fn(20, 20, |x, y| ::image::Rgb([(x * 12) as u8, (y * 12) as u8, ((x + y) * 5) as u8]));
        std::fs::create_dir_all(root.join("images")).unwrap();
        photo.save(root.join(format!("images/{s}.png"))).unwrap();
    }
    root
}

#[test]
fn evaluate_checks_the_prediction_folder() {
    let scene = small_scene("scene");
    let pred = temp_dir("pred");
    let opts = EvalOptions::default();
    // Nothing there: both test views are named.
    let err = format!("{:#}", evaluate(&pred, &scene, &opts).unwrap_err());
    assert!(err.contains("c.png") && err.contains("d.png") && err.contains("2 of 2"), "{err}");

    // 8-bit predictions of the right size, one 16-bit, plus files for other views.
    for s in ["c", "d"] {
        let gt = read_ids(&scene.join(format!("gt_instance/{s}.png")), None, "gt").unwrap();
        let p = relabel(&gt, |v| if v == 300 { 2 } else { v });
        save8(&pred.join(format!("{s}.png")), &p);
    }
    save8(&pred.join("a.png"), &frame(20, 20, &[]));
    save8(&pred.join("zzz.png"), &frame(20, 20, &[]));
    std::fs::write(pred.join("notes.txt"), b"x").unwrap();
    let r = evaluate(&pred, &scene, &opts).unwrap();
    assert_eq!(r.test_views, ["c", "d"]);
    assert_eq!(r.ignored_files, 2);
    assert!(close(r.replica.miou, 1.0) && close(r.panoptic.pq, 1.0) && close(r.lerf.miou.unwrap(), 1.0), "{r:?}");
    assert!(r.image.is_none());
    assert!(format_table(&r).contains("PQ^scene"));
    // The metrics go anywhere but into the scene, also a subfolder of it that is not there yet.
    let args = |out: PathBuf| EvalArgs { pred: pred.clone(), scene: scene.clone(), out: Some(out), gt: "gt_instance".into(), rgb: None };
    let err = format!("{:#}", run_eval(&args(scene.join("metrics/new/m.json"))).unwrap_err());
    assert!(err.contains("inside the scene folder"), "{err}");
    assert!(!scene.join("metrics").exists(), "nothing was created in the scene");
    let err = format!("{:#}", run_eval(&args(pred.join("c.png"))).unwrap_err());
    assert!(err.contains("which eval reads"), "{err}");
    assert!(read_ids(&pred.join("c.png"), None, "prediction").is_ok(), "the prediction is as it was");
    let elsewhere = temp_dir("eval-out").join("new/m.json");
    run_eval(&args(elsewhere.clone())).unwrap();
    assert!(elsewhere.is_file());

    // A wrong size names the file and both sizes.
    save8(&pred.join("d.png"), &frame(21, 20, &[]));
    let err = format!("{:#}", evaluate(&pred, &scene, &opts).unwrap_err());
    assert!(err.contains("d.png") && err.contains("21×20") && err.contains("20×20"), "{err}");
    // An RGB PNG or a broken file is an error naming it.
    ::image::RgbImage::new(20, 20).save(pred.join("d.png")).unwrap();
    let err = format!("{:#}", evaluate(&pred, &scene, &opts).unwrap_err());
    assert!(err.contains("d.png") && err.contains("RGB"), "{err}");
    std::fs::write(pred.join("d.png"), b"\x89PNG\r\n\x1a\nnot really").unwrap();
    let err = format!("{:#}", evaluate(&pred, &scene, &opts).unwrap_err());
    assert!(err.contains("d.png"), "{err}");

    // Palette PNGs with different palettes: refused (their indices are not comparable).
    let gt_c = read_ids(&scene.join("gt_instance/c.png"), None, "gt").unwrap();
    let gt_d = read_ids(&scene.join("gt_instance/d.png"), None, "gt").unwrap();
    let save_palette = |path: &Path, ids: &IdMap, palette: &[[u8; 3]]| {
        let idx: Vec<u8> = ids.ids.iter().map(|&i| i as u8).collect();
        std::fs::write(path, crate::scene::test_util::palette_png(palette, ids.width, ids.height, &idx)).unwrap();
    };
    let palette: Vec<[u8; 3]> = (0..=255u8).map(|i| [i, 255 - i, i / 2]).collect();
    let shuffled: Vec<[u8; 3]> = (0..=255u8).map(|i| [255 - i, i, i / 3]).collect();
    save_palette(&pred.join("c.png"), &gt_c, &palette);
    save_palette(&pred.join("d.png"), &gt_d, &palette);
    assert!(evaluate(&pred, &scene, &opts).is_ok(), "one shared palette reads by index");
    save_palette(&pred.join("d.png"), &gt_d, &shuffled);
    let err = format!("{:#}", evaluate(&pred, &scene, &opts).unwrap_err());
    assert!(err.contains("d.png") && err.contains("palette"), "{err}");
    save16(&pred.join("c.png"), &gt_c);

    // RGB renders: identical to the photos gives the PSNR cap and SSIM 1; a missing one is named.
    let gt = read_ids(&scene.join("gt_instance/d.png"), None, "gt").unwrap();
    save16(&pred.join("d.png"), &gt);
    std::fs::create_dir_all(pred.join("rgb")).unwrap();
    std::fs::copy(scene.join("images/c.png"), pred.join("rgb/c.png")).unwrap();
    let err = format!("{:#}", evaluate(&pred, &scene, &opts).unwrap_err());
    assert!(err.contains("rgb/d.png") || err.contains("rgb\\d.png"), "{err}");
    std::fs::copy(scene.join("images/d.png"), pred.join("rgb/d.png")).unwrap();
    let r = evaluate(&pred, &scene, &opts).unwrap();
    let im = r.image.unwrap();
    assert!(close(im.psnr, image::PSNR_CAP_DB) && close(im.ssim, 1.0), "{im:?}");

    // No splits.json: a clear error.
    std::fs::remove_file(scene.join("splits.json")).unwrap();
    let err = format!("{:#}", evaluate(&pred, &scene, &opts).unwrap_err());
    assert!(err.contains("splits.json"), "{err}");
    let _ = std::fs::remove_dir_all(&scene);
    let _ = std::fs::remove_dir_all(&pred);
}

#[test]
fn synthetic_scene_ground_truth_scores_one_and_sam_masks_less() {
    let root = temp_dir("synth");
    crate::synth::generate(&crate::synth::SynthConfig::from_preset("tiny", 0).unwrap(), &root).unwrap();
    let opts = EvalOptions::default();
    // The ground truth itself is refused as a prediction; a copy of it scores 1.
    let err = format!("{:#}", evaluate(&root.join("gt_instance"), &root, &opts).unwrap_err());
    assert!(err.contains("ground truth"), "{err}");
    let copy = temp_dir("synth-gt-copy");
    for entry in std::fs::read_dir(root.join("gt_instance")).unwrap() {
        let p = entry.unwrap().path();
        std::fs::copy(&p, copy.join(p.file_name().unwrap())).unwrap();
    }
    let r = evaluate(&copy, &root, &opts).unwrap();
    let all = [r.replica.miou, r.replica.precision, r.replica.recall, r.replica.f_score, r.panoptic.pq, r.panoptic.sq, r.panoptic.rq];
    assert!(all.iter().all(|&v| close(v, 1.0)), "{r:?}");
    assert!(close(r.lerf.miou.unwrap(), 1.0) && close(r.lerf.mbiou.unwrap(), 1.0), "{:?}", r.lerf);
    assert!(r.ignored_files > 0);
    let s = evaluate(&root.join("object_mask"), &root, &opts).unwrap();
    assert!(s.replica.miou < 0.95 && s.panoptic.pq < 0.9, "{s:?}");
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_dir_all(&copy);
}
