//! The published segmentation metrics (METHOD.md §5), on in-memory id maps.
//!
//! Ids are arbitrary labels: only equality matters, so a prediction may use any numbering. Every
//! function takes the test frames in the same order for ground truth and prediction.

use std::collections::{BTreeMap, HashMap};

use serde::Serialize;

/// A per-pixel id map (row-major).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct IdMap {
    pub width: u32,
    pub height: u32,
    pub ids: Vec<u32>,
}

impl IdMap {
    pub fn new(width: u32, height: u32, ids: Vec<u32>) -> IdMap {
        assert_eq!(ids.len(), width as usize * height as usize, "id map size");
        IdMap { width, height, ids }
    }

    /// Builds a map from rows of ids (for tests and small examples).
    pub fn from_rows(rows: &[&[u32]]) -> IdMap {
        let h = rows.len() as u32;
        let w = rows.first().map_or(0, |r| r.len()) as u32;
        assert!(rows.iter().all(|r| r.len() as u32 == w), "ragged rows");
        IdMap::new(w, h, rows.concat())
    }
}

fn check_frames(gt: &[IdMap], pred: &[IdMap]) {
    assert_eq!(gt.len(), pred.len(), "as many predicted frames as ground-truth frames");
    for (g, p) in gt.iter().zip(pred) {
        assert_eq!((g.width, g.height), (p.width, p.height), "frame sizes differ");
    }
}

/// Pixel counts of every (gt, pred) id pair in one frame, with per-id areas.
struct Overlap {
    pairs: HashMap<(u32, u32), u64>,
    gt_area: HashMap<u32, u64>,
    pred_area: HashMap<u32, u64>,
}

fn overlap(g: &IdMap, p: &IdMap) -> Overlap {
    let mut pairs: HashMap<(u32, u32), u64> = HashMap::new();
    for (&a, &b) in g.ids.iter().zip(&p.ids) {
        *pairs.entry((a, b)).or_default() += 1;
    }
    let mut gt_area: HashMap<u32, u64> = HashMap::new();
    let mut pred_area: HashMap<u32, u64> = HashMap::new();
    for (&(a, b), &n) in &pairs {
        *gt_area.entry(a).or_default() += n;
        *pred_area.entry(b).or_default() += n;
    }
    Overlap { pairs, gt_area, pred_area }
}

fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 { a / b } else { 0.0 }
}

// ---------------------------------------------------------------------------------------------
// Replica style (Gaga's protocol)

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReplicaMetrics {
    /// Mean over ground-truth ids of the IoU of the id's assigned prediction.
    pub miou: f64,
    /// Matches with IoU > 0.5 over the number of predicted ids.
    pub precision: f64,
    /// Matches with IoU > 0.5 over the number of ground-truth ids.
    pub recall: f64,
    pub f_score: f64,
    pub gt_ids: usize,
    pub pred_ids: usize,
    pub matches: usize,
}

/// IoU matrix [#GT ids × max(#GT, #pred)], each entry the mean over the frames where the GT id
/// appears; one-to-one assignment maximising the total IoU (GT id 0 is an ordinary id).
pub fn replica(gt: &[IdMap], pred: &[IdMap]) -> ReplicaMetrics {
    check_frames(gt, pred);
    let mut sums: BTreeMap<u32, HashMap<u32, f64>> = BTreeMap::new();
    let mut frames_with: BTreeMap<u32, u64> = BTreeMap::new();
    let mut pred_ids: std::collections::BTreeSet<u32> = Default::default();
    for (g, p) in gt.iter().zip(pred) {
        let o = overlap(g, p);
        pred_ids.extend(o.pred_area.keys().copied());
        for &id in o.gt_area.keys() {
            *frames_with.entry(id).or_default() += 1;
            sums.entry(id).or_default();
        }
        for (&(a, b), &inter) in &o.pairs {
            let union = o.gt_area[&a] + o.pred_area[&b] - inter;
            *sums.entry(a).or_default().entry(b).or_default() += inter as f64 / union as f64;
        }
    }
    let n_gt = frames_with.len();
    let n_pred = pred_ids.len();
    if n_gt == 0 {
        return ReplicaMetrics { miou: 0.0, precision: 0.0, recall: 0.0, f_score: 0.0, gt_ids: 0, pred_ids: n_pred, matches: 0 };
    }
    // Predicted ids that overlap no GT id can only be assigned at IoU 0, like the zero padding
    // columns: leaving them out of the matrix does not change the assignment's value.
    let mut cols: BTreeMap<u32, usize> = BTreeMap::new();
    for row in sums.values() {
        for &b in row.keys() {
            let next = cols.len();
            cols.entry(b).or_insert(next);
        }
    }
    let n_cols = n_gt.max(cols.len());
    let mut matrix = vec![0.0f64; n_gt * n_cols];
    for (r, (a, row)) in sums.iter().enumerate() {
        let frames = frames_with[a] as f64;
        for (b, s) in row {
            matrix[r * n_cols + cols[b]] = s / frames;
        }
    }
    let (rows, assigned) = lsap::solve(n_gt, n_cols, &matrix, true).unwrap_or_default();
    let paired: Vec<f64> = rows.iter().zip(&assigned).map(|(&r, &c)| matrix[r * n_cols + c]).collect();
    let miou = paired.iter().sum::<f64>() / n_gt as f64;
    let matches = paired.iter().filter(|&&v| v > 0.5).count();
    let precision = ratio(matches as f64, n_pred as f64);
    let recall = ratio(matches as f64, n_gt as f64);
    let f_score = ratio(2.0 * precision * recall, precision + recall);
    ReplicaMetrics { miou, precision, recall, f_score, gt_ids: n_gt, pred_ids: n_pred, matches }
}

// ---------------------------------------------------------------------------------------------
// Messy Rooms style PQ^scene (Panoptic Lifting's code, as Contrastive Lift and Unified-Lift run it)

#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct PqClass {
    pub pq: f64,
    pub sq: f64,
    pub rq: f64,
    pub tp: usize,
    pub fp: usize,
    #[serde(rename = "fn")]
    pub fn_: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PanopticMetrics {
    /// Mean of the classes' PQ (background = stuff, foreground = things).
    pub pq: f64,
    /// Mean of the classes' SQ.
    pub sq: f64,
    /// Mean of the classes' RQ.
    pub rq: f64,
    /// None where the class is absent or non-robust (under 0.5 % of the pixels) and dropped.
    pub things: Option<PqClass>,
    pub stuff: Option<PqClass>,
    /// The predicted id taken as background (largest total area).
    pub background_pred_id: Option<u32>,
}

const STUFF: u8 = 0;
const THING: u8 = 1;
const ROBUST_FRACTION: f64 = 0.005;

/// PQ^scene over all frames concatenated into one pixel list. GT id 0 is the background (stuff),
/// other GT ids are things; the predicted id with the largest total area is the background.
/// As in Panoptic Lifting's `panoptic_quality`: a class (stuff or things) covering under 0.5 % of the
/// pixels in the prediction or the ground truth is dropped (its pixels become void); pairs of one
/// class with IoU > 0.5 match (IoU with void pixels left out of the union); unmatched segments
/// more than half void are not counted; PQ, SQ and RQ are means over the remaining classes.
pub fn panoptic(gt: &[IdMap], pred: &[IdMap]) -> PanopticMetrics {
    check_frames(gt, pred);
    let mut pairs: HashMap<(u32, u32), u64> = HashMap::new();
    for (g, p) in gt.iter().zip(pred) {
        for (k, n) in overlap(g, p).pairs {
            *pairs.entry(k).or_default() += n;
        }
    }
    let mut pred_area: BTreeMap<u32, u64> = BTreeMap::new();
    for (&(_, b), &n) in &pairs {
        *pred_area.entry(b).or_default() += n;
    }
    // Largest area wins; ties go to the smallest id so the choice is reproducible.
    let background = pred_area.iter().max_by(|x, y| x.1.cmp(y.1).then(y.0.cmp(x.0))).map(|(&id, _)| id);
    let pred_class = |b: u32| if Some(b) == background { STUFF } else { THING };
    let gt_class = |a: u32| if a == 0 { STUFF } else { THING };

    let total: u64 = pairs.values().sum();
    let mut pred_count = [0u64; 2];
    let mut gt_count = [0u64; 2];
    for (&(a, b), &n) in &pairs {
        gt_count[gt_class(a) as usize] += n;
        pred_count[pred_class(b) as usize] += n;
    }
    let kept: Vec<bool> = (0..2)
        .map(|c| {
            let present = pred_count[c] > 0 || gt_count[c] > 0;
            let small = |n: u64| n > 0 && (n as f64) < ROBUST_FRACTION * total as f64;
            present && !small(pred_count[c]) && !small(gt_count[c])
        })
        .collect();

    // Segments: (class, instance); stuff has instance 0; None is void.
    type Seg = Option<(u8, u32)>;
    let pseg = |b: u32| -> Seg {
        let c = pred_class(b);
        kept[c as usize].then_some((c, if c == STUFF { 0 } else { b }))
    };
    let gseg = |a: u32| -> Seg {
        let c = gt_class(a);
        kept[c as usize].then_some((c, if c == STUFF { 0 } else { a }))
    };
    let mut inter: BTreeMap<(Seg, Seg), u64> = BTreeMap::new();
    let mut p_area: BTreeMap<Seg, u64> = BTreeMap::new();
    let mut g_area: BTreeMap<Seg, u64> = BTreeMap::new();
    for (&(a, b), &n) in &pairs {
        let (ps, gs) = (pseg(b), gseg(a));
        *inter.entry((ps, gs)).or_default() += n;
        *p_area.entry(ps).or_default() += n;
        *g_area.entry(gs).or_default() += n;
    }
    let mut iou_sum = [0.0f64; 2];
    let mut tp = [0usize; 2];
    let mut fp = [0usize; 2];
    let mut fneg = [0usize; 2];
    let mut p_matched = std::collections::BTreeSet::new();
    let mut g_matched = std::collections::BTreeSet::new();
    for (&(ps, gs), &n) in &inter {
        let (Some(p), Some(g)) = (ps, gs) else { continue };
        if p.0 != g.0 {
            continue;
        }
        let p_void = inter.get(&(ps, None)).copied().unwrap_or(0);
        let void_g = inter.get(&(None, gs)).copied().unwrap_or(0);
        let union = p_area[&ps] - p_void + g_area[&gs] - void_g - n;
        let iou = n as f64 / union as f64;
        if iou > 0.5 {
            p_matched.insert(ps);
            g_matched.insert(gs);
            iou_sum[p.0 as usize] += iou;
            tp[p.0 as usize] += 1;
        }
    }
    for (&gs, &area) in &g_area {
        let Some(g) = gs else { continue };
        if g_matched.contains(&gs) {
            continue;
        }
        let void_g = inter.get(&(None, gs)).copied().unwrap_or(0);
        if void_g as f64 / area as f64 > 0.5 {
            continue;
        }
        fneg[g.0 as usize] += 1;
    }
    for (&ps, &area) in &p_area {
        let Some(p) = ps else { continue };
        if p_matched.contains(&ps) {
            continue;
        }
        let p_void = inter.get(&(ps, None)).copied().unwrap_or(0);
        if p_void as f64 / area as f64 > 0.5 {
            continue;
        }
        fp[p.0 as usize] += 1;
    }
    let class = |c: usize| -> Option<PqClass> {
        kept[c].then(|| {
            let denom = tp[c] as f64 + 0.5 * fp[c] as f64 + 0.5 * fneg[c] as f64;
            PqClass {
                pq: ratio(iou_sum[c], denom),
                sq: ratio(iou_sum[c], tp[c] as f64),
                rq: ratio(tp[c] as f64, denom),
                tp: tp[c],
                fp: fp[c],
                fn_: fneg[c],
            }
        })
    };
    let (stuff, things) = (class(STUFF as usize), class(THING as usize));
    let classes: Vec<&PqClass> = [&stuff, &things].into_iter().flatten().collect();
    let mean = |f: fn(&PqClass) -> f64| ratio(classes.iter().map(|c| f(c)).sum(), classes.len() as f64);
    PanopticMetrics { pq: mean(|c| c.pq), sq: mean(|c| c.sq), rq: mean(|c| c.rq), things, stuff, background_pred_id: background }
}

// ---------------------------------------------------------------------------------------------
// LERF-Mask style (Gaussian Grouping's protocol, on generated scenes)

/// Prompts and scored views need at least this many ground-truth pixels.
pub const LERF_MIN_PIXELS: usize = 50;
/// An id is selected when this fraction of its own area in the prompt view lies in the prompt.
pub const LERF_SELECT: f64 = 0.7;

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LerfObject {
    pub gt_id: u32,
    pub selected_ids: usize,
    pub views: usize,
    pub iou: f64,
    pub biou: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LerfMetrics {
    /// Mean over prompts of the mean IoU over their scored views; None without any prompt.
    pub miou: Option<f64>,
    /// The same for boundary IoU.
    pub mbiou: Option<f64>,
    pub prompts: usize,
    pub objects: Vec<LerfObject>,
}

/// Prompts are the GT objects (id ≠ 0) with at least 50 pixels in the first frame; a prompt
/// selects the predicted ids whose first-frame region lies more than 70 % inside it; each prompt
/// is scored in the other frames where its object has at least 50 pixels, by IoU and boundary IoU
/// of the union of the selected ids against the object's mask. Prompts without such a frame are
/// not counted.
pub fn lerf(gt: &[IdMap], pred: &[IdMap]) -> LerfMetrics {
    check_frames(gt, pred);
    let mut objects = Vec::new();
    if let (Some(g0), Some(p0)) = (gt.first(), pred.first()) {
        let o = overlap(g0, p0);
        let mut prompts: Vec<u32> = o.gt_area.iter().filter(|(&a, &n)| a != 0 && n as usize >= LERF_MIN_PIXELS).map(|(&a, _)| a).collect();
        prompts.sort_unstable();
        for obj in prompts {
            let selected: Vec<u32> = o
                .pred_area
                .iter()
                .filter(|(&b, &area)| o.pairs.get(&(obj, b)).copied().unwrap_or(0) as f64 / area as f64 > LERF_SELECT)
                .map(|(&b, _)| b)
                .collect();
            let (mut iou, mut biou, mut views) = (0.0, 0.0, 0);
            for (g, p) in gt.iter().zip(pred).skip(1) {
                let gm: Vec<bool> = g.ids.iter().map(|&a| a == obj).collect();
                if gm.iter().filter(|&&v| v).count() < LERF_MIN_PIXELS {
                    continue;
                }
                let pm: Vec<bool> = p.ids.iter().map(|b| selected.contains(b)).collect();
                iou += mask_iou(&gm, &pm);
                biou += boundary_iou(&gm, &pm, g.width as usize, g.height as usize);
                views += 1;
            }
            if views > 0 {
                objects.push(LerfObject {
                    gt_id: obj,
                    selected_ids: selected.len(),
                    views,
                    iou: iou / views as f64,
                    biou: biou / views as f64,
                });
            }
        }
    }
    let n = objects.len();
    let mean = |f: fn(&LerfObject) -> f64| (n > 0).then(|| objects.iter().map(f).sum::<f64>() / n as f64);
    LerfMetrics { miou: mean(|o| o.iou), mbiou: mean(|o| o.biou), prompts: n, objects }
}

/// IoU of two binary masks (0 when both are empty).
pub fn mask_iou(a: &[bool], b: &[bool]) -> f64 {
    let (mut i, mut u) = (0u64, 0u64);
    for (&x, &y) in a.iter().zip(b) {
        i += (x && y) as u64;
        u += (x || y) as u64;
    }
    ratio(i as f64, u as f64)
}

/// Boundary of a mask: the mask minus its erosion by a 3×3 square repeated
/// `d = max(1, round(0.02 · diagonal))` times, pixels outside the image counting as background (so
/// a mask cut by the image border has a boundary there).
pub fn mask_boundary(mask: &[bool], w: usize, h: usize) -> Vec<bool> {
    let d = ((0.02 * ((w * w + h * h) as f64).sqrt()).round() as usize).max(1);
    // d iterations of a 3×3 erosion = one (2d+1)×(2d+1) erosion, which is separable.
    let rows = erode_1d(mask, w, h, d, true);
    let eroded = erode_1d(&rows, w, h, d, false);
    mask.iter().zip(&eroded).map(|(&m, &e)| m && !e).collect()
}

/// Keeps a pixel when the 2d+1 pixels centred on it along a row (or column) are all set and inside.
fn erode_1d(mask: &[bool], w: usize, h: usize, d: usize, along_rows: bool) -> Vec<bool> {
    let (lines, len) = if along_rows { (h, w) } else { (w, h) };
    let at = |line: usize, k: usize| if along_rows { line * w + k } else { k * w + line };
    let mut out = vec![false; w * h];
    let mut run_left = vec![0usize; len];
    for line in 0..lines {
        let mut run = 0;
        for k in 0..len {
            run = if mask[at(line, k)] { run + 1 } else { 0 };
            run_left[k] = run;
        }
        let mut run_right = 0;
        for k in (0..len).rev() {
            run_right = if mask[at(line, k)] { run_right + 1 } else { 0 };
            out[at(line, k)] = run_left[k] > d && run_right > d;
        }
    }
    out
}

/// Boundary IoU of two masks (Cheng et al. 2021, as Gaussian Grouping computes it).
pub fn boundary_iou(gt: &[bool], pred: &[bool], w: usize, h: usize) -> f64 {
    mask_iou(&mask_boundary(gt, w, h), &mask_boundary(pred, w, h))
}
