//! HDBSCAN* clustering of feature vectors (Campello, Moulavi & Sander 2013; McInnes, Healy &
//! Astels 2017), matching the Python `hdbscan` library's defaults: Euclidean metric,
//! excess-of-mass (EOM) cluster selection, `allow_single_cluster = false`,
//! `cluster_selection_epsilon = 0`, no maximum cluster size.
//!
//! Pipeline of [`hdbscan`]: core distances (distance to the `min_samples`-th nearest neighbour,
//! the point itself counted) → mutual-reachability distance `max(core(a), core(b), d(a, b))` →
//! minimum spanning tree of the dense mutual-reachability graph (Prim) → single-linkage
//! hierarchy → condensed tree (only splits that leave `min_cluster_size` points on both sides
//! make new clusters; smaller pieces "fall out" as points) → cluster stabilities → EOM selection
//! (the root excluded) → labels, `None` for noise. Same input, same output: ties are broken by
//! point index and nothing depends on rayon's scheduling.
//!
//! Cost: the kNN pass and Prim's algorithm each evaluate O(n²) distances — O(n² · dim) time,
//! O(n · dim) memory, as the graph is never stored — parallelised with rayon; the later steps are
//! O(n log n). That suits up to roughly 10⁴ points. A scene has 10⁵–10⁶ Gaussians, each with a
//! feature vector (the OmniSeg3D-GS baseline clusters those with HDBSCAN and sweeps
//! `min_cluster_size`), so [`hdbscan_subsampled`] clusters a seeded random subsample and gives
//! every point the label of its nearest labelled subsample point, O(n · m · dim) for m labelled
//! points, so a sweep stays cheap while the exact run grows quadratically (about 1 s at 10⁴
//! points in a debug build; minutes at 10⁵, hours at 10⁶).

use std::collections::VecDeque;

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

/// HDBSCAN parameters (the Python library's names).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HdbscanParams {
    /// Smallest number of points a cluster may have; values below 2 act as 2.
    pub min_cluster_size: usize,
    /// k for the core distance: the distance to the k-th nearest neighbour, the point itself
    /// counted (as sklearn and `hdbscan` do), so 1 gives plain single linkage. Clamped to 1..=n.
    pub min_samples: usize,
}

impl Default for HdbscanParams {
    /// The Python library's defaults: `min_cluster_size = 5`, `min_samples = min_cluster_size`.
    fn default() -> Self {
        Self { min_cluster_size: 5, min_samples: 5 }
    }
}

/// HDBSCAN* of `points` (n × `dim`, row-major; trailing values that fill no whole row are
/// ignored, and `dim = 0` gives no points). Returns a label per point: `Some(cluster)` with
/// clusters numbered from 0 in the order of the condensed tree (as the Python library numbers
/// them), `None` for noise. Non-finite coordinates do not panic but give unspecified labels.
pub fn hdbscan(points: &[f32], dim: usize, params: &HdbscanParams) -> Vec<Option<u32>> {
    let n = num_rows(points, dim);
    let min_cluster_size = params.min_cluster_size.max(2);
    // The root is not selectable, so a clustering needs a split into two clusters of
    // min_cluster_size each; fewer points are all noise (this also covers n = 0 and n = 1).
    if n / 2 < min_cluster_size {
        return vec![None; n];
    }
    let points = &points[..n * dim];
    let core = core_distances_sq(points, dim, params.min_samples.clamp(1, n));
    let merges = single_linkage(n, prim_mst(points, dim, &core));
    let tree = condense(n, &merges, min_cluster_size);
    let selected = select_eom(&tree, &stabilities(&tree));
    labels(&tree, &selected)
}

/// [`hdbscan`] for large inputs: clusters a seeded random subsample of at most `max_points`
/// points (all of them when there are no more), then gives every point — subsample noise
/// included — the label of its nearest labelled subsample point (ties: the lowest index), so
/// all points get `Some` unless no cluster was found. Deterministic per `seed` (on a given
/// platform: `SmallRng` differs between 32- and 64-bit targets).
pub fn hdbscan_subsampled(
    points: &[f32],
    dim: usize,
    params: &HdbscanParams,
    max_points: usize,
    seed: u64,
) -> Vec<Option<u32>> {
    let n = num_rows(points, dim);
    let idx = subsample(n, max_points, seed);
    let sub: Vec<f32> = idx.iter().flat_map(|&i| row(points, dim, i).iter().copied()).collect();
    let sub_labels = hdbscan(&sub, dim, params);
    // The labelled subsample points are the references every point is matched to.
    let refs: Vec<(usize, u32)> =
        idx.iter().zip(&sub_labels).filter_map(|(&i, l)| l.map(|l| (i, l))).collect();
    if refs.is_empty() {
        return vec![None; n];
    }
    let mut own = vec![None; n];
    for &(i, l) in &refs {
        own[i] = Some(l);
    }
    (0..n)
        .into_par_iter()
        .map(|i| {
            // A labelled point keeps its label even if a duplicate elsewhere has another one.
            if own[i].is_some() {
                return own[i];
            }
            let p = row(points, dim, i);
            // Iterator::min_by keeps the first of equal minima, so ties go to the lowest index.
            refs.iter()
                .map(|&(j, l)| (sq_dist(p, row(points, dim, j)), l))
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .map(|(_, l)| l)
        })
        .collect()
}

/// Below this many items a rayon job stays on one thread (the split would cost more).
const PAR_MIN_LEN: usize = 512;

/// Whole rows in `points`; none when `dim` is 0.
fn num_rows(points: &[f32], dim: usize) -> usize {
    points.len().checked_div(dim).unwrap_or(0)
}

fn row(points: &[f32], dim: usize, i: usize) -> &[f32] {
    &points[i * dim..(i + 1) * dim]
}

/// Squared Euclidean distance, summed in 8 lanes so the compiler can vectorise it (a fixed
/// summation order, so results are reproducible).
fn sq_dist(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| (x - y) * (x - y)).sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            let d = x[k] - y[k];
            acc[k] += d * d;
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Squared core distance of each point: the squared distance to its k-th nearest neighbour,
/// the point itself (distance 0) counted as the first.
fn core_distances_sq(points: &[f32], dim: usize, k: usize) -> Vec<f32> {
    let n = num_rows(points, dim);
    if k <= 1 {
        return vec![0.0; n];
    }
    (0..n)
        .into_par_iter()
        .map_init(
            || Vec::with_capacity(n),
            |dists: &mut Vec<f32>, i| {
                let p = row(points, dim, i);
                dists.clear();
                dists.extend(points.chunks_exact(dim).map(|q| sq_dist(p, q)));
                *dists.select_nth_unstable_by(k - 1, f32::total_cmp).1
            },
        )
        .collect()
}

/// An MST edge: its two points and their mutual-reachability distance (not squared).
#[derive(Debug, Clone, Copy)]
struct Edge {
    a: usize,
    b: usize,
    dist: f32,
}

/// Prim's algorithm on the implicit complete mutual-reachability graph, in squared distances
/// (the same tree, as squaring is monotone). O(n²) distance evaluations, O(n) memory.
fn prim_mst(points: &[f32], dim: usize, core_sq: &[f32]) -> Vec<Edge> {
    let n = core_sq.len();
    let mut edges = Vec::with_capacity(n.saturating_sub(1));
    // Points outside the tree, each with its cheapest squared distance to the tree and the tree
    // point at the other end (three parallel arrays, compacted as points join).
    let mut rest: Vec<usize> = (1..n).collect();
    let mut best = vec![f32::INFINITY; rest.len()];
    let mut from = vec![0usize; rest.len()];
    let mut newest = 0;
    while !rest.is_empty() {
        let (p, core_p) = (row(points, dim, newest), core_sq[newest]);
        // Relax every outside point against the newest tree point and pick the cheapest; the
        // (distance, index) order is total, so the choice does not depend on the thread split.
        let next = rest
            .par_iter()
            .zip(best.par_iter_mut())
            .zip(from.par_iter_mut())
            .enumerate()
            .with_min_len(PAR_MIN_LEN)
            .map(|(pos, ((&j, best_j), from_j))| {
                let d = sq_dist(p, row(points, dim, j)).max(core_p).max(core_sq[j]);
                if d < *best_j {
                    *best_j = d;
                    *from_j = newest;
                }
                (*best_j, j, pos)
            })
            .min_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
        let Some((d, j, pos)) = next else { break };
        edges.push(Edge { a: from[pos], b: j, dist: d.sqrt() });
        rest.swap_remove(pos);
        best.swap_remove(pos);
        from.swap_remove(pos);
        newest = j;
    }
    edges
}

/// A single-linkage merge, scipy style: node `n + i` for the i-th merge joins `left` and
/// `right` (points are nodes 0..n) at distance `dist`, holding `size` points.
#[derive(Debug, Clone, Copy)]
struct Merge {
    left: usize,
    right: usize,
    dist: f32,
    size: usize,
}

/// The single-linkage dendrogram of an MST: its edges in increasing distance, joined with a
/// union–find. The last merge is the root.
fn single_linkage(n: usize, mut edges: Vec<Edge>) -> Vec<Merge> {
    // A stable sort: equal distances keep Prim's order, so the dendrogram is deterministic.
    edges.sort_by(|x, y| x.dist.total_cmp(&y.dist));
    let mut uf: Vec<usize> = (0..n + edges.len()).collect();
    let mut merges: Vec<Merge> = Vec::with_capacity(edges.len());
    for (i, e) in edges.iter().enumerate() {
        let (ra, rb) = (find(&mut uf, e.a), find(&mut uf, e.b));
        let size_of = |r: usize| if r < n { 1 } else { merges[r - n].size };
        let size = size_of(ra) + size_of(rb);
        merges.push(Merge { left: ra, right: rb, dist: e.dist, size });
        uf[ra] = n + i;
        uf[rb] = n + i;
    }
    merges
}

/// Union–find root of `x`, with path compression.
fn find(uf: &mut [usize], mut x: usize) -> usize {
    let mut root = x;
    while uf[root] != root {
        root = uf[root];
    }
    while uf[x] != root {
        let next = uf[x];
        uf[x] = root;
        x = next;
    }
    root
}

/// The condensed tree. Clusters are numbered top-down — 0 is the root, and children come after
/// their parent in the breadth-first order of the dendrogram, as the Python library numbers
/// them — and each point records the cluster it falls out of and at which λ = 1 / distance.
#[derive(Debug, Clone, PartialEq)]
struct CondensedTree {
    /// Parent of each cluster (the root's is itself).
    parent: Vec<usize>,
    /// λ at which each cluster appears (0 for the root).
    birth: Vec<f64>,
    /// Points in each cluster when it appears.
    size: Vec<usize>,
    /// The cluster each point falls out of.
    point_cluster: Vec<usize>,
    /// λ at which each point falls out.
    point_lambda: Vec<f64>,
}

/// λ = 1 / distance; duplicate points (distance 0) separate at λ = ∞.
fn lambda(dist: f32) -> f64 {
    if dist > 0.0 {
        1.0 / f64::from(dist)
    } else {
        f64::INFINITY
    }
}

/// Condenses the dendrogram: a split makes two new clusters only when both sides have
/// `min_cluster_size` points; otherwise the small side's points fall out of the current cluster
/// and the large side (if any) goes on as that same cluster.
fn condense(n: usize, merges: &[Merge], min_cluster_size: usize) -> CondensedTree {
    let mut tree = CondensedTree {
        parent: vec![0],
        birth: vec![0.0],
        size: vec![n],
        point_cluster: vec![0; n],
        point_lambda: vec![0.0; n],
    };
    let node_size = |node: usize| if node < n { 1 } else { merges[node - n].size };
    let mut queue = VecDeque::new();
    if !merges.is_empty() {
        queue.push_back((n + merges.len() - 1, 0));
    }
    let mut stack = Vec::new();
    while let Some((node, cluster)) = queue.pop_front() {
        // Only dendrogram nodes with at least min_cluster_size ≥ 2 points are queued, never points.
        let Some(m) = node.checked_sub(n).and_then(|i| merges.get(i)) else { continue };
        let l = lambda(m.dist);
        let big = [m.left, m.right].map(|c| node_size(c) >= min_cluster_size);
        if big[0] && big[1] {
            for child in [m.left, m.right] {
                tree.parent.push(cluster);
                tree.birth.push(l);
                tree.size.push(node_size(child));
                queue.push_back((child, tree.parent.len() - 1));
            }
            continue;
        }
        for (child, big) in [(m.left, big[0]), (m.right, big[1])] {
            if big {
                queue.push_back((child, cluster));
                continue;
            }
            stack.push(child);
            while let Some(x) = stack.pop() {
                match x.checked_sub(n).and_then(|i| merges.get(i)) {
                    Some(sub) => stack.extend([sub.left, sub.right]),
                    None => {
                        tree.point_cluster[x] = cluster;
                        tree.point_lambda[x] = l;
                    }
                }
            }
        }
    }
    tree
}

/// λ_end − λ_start, taking ∞ − ∞ as 0 (duplicates: a cluster born and gone at distance 0).
fn persistence(end: f64, start: f64) -> f64 {
    if end == start {
        0.0
    } else {
        end - start
    }
}

/// Stability of each cluster: Σ over its points of (λ_fall_out − λ_birth), where a child
/// cluster's points count as falling out when the child appears.
fn stabilities(tree: &CondensedTree) -> Vec<f64> {
    let mut stability = vec![0.0; tree.parent.len()];
    for (&c, &l) in tree.point_cluster.iter().zip(&tree.point_lambda) {
        stability[c] += persistence(l, tree.birth[c]);
    }
    for c in 1..tree.parent.len() {
        let p = tree.parent[c];
        stability[p] += persistence(tree.birth[c], tree.birth[p]) * tree.size[c] as f64;
    }
    stability
}

/// Excess-of-mass selection: a cluster is kept when its stability is at least the best its
/// descendants can add up to (ties favour the parent, as in the Python library), and selected
/// when no ancestor below the root is kept too. The root is never selectable.
fn select_eom(tree: &CondensedTree, stability: &[f64]) -> Vec<bool> {
    let m = tree.parent.len();
    let mut keep = vec![false; m];
    let mut children_best = vec![0.0; m];
    // Children have larger numbers than their parent: a reverse sweep sees subtrees first.
    for c in (1..m).rev() {
        let best = if children_best[c] > stability[c] {
            children_best[c]
        } else {
            keep[c] = true;
            stability[c]
        };
        children_best[tree.parent[c]] += best;
    }
    let mut selected = vec![false; m];
    // covered: some proper ancestor other than the root is kept, which then wins over c.
    let mut covered = vec![false; m];
    for c in 1..m {
        let p = tree.parent[c];
        covered[c] = p != 0 && (covered[p] || keep[p]);
        selected[c] = keep[c] && !covered[c];
    }
    selected
}

/// Point labels: a point belongs to the selected cluster at or above the cluster it fell out
/// of, if any. Selected clusters are numbered 0.. in condensed-tree order.
fn labels(tree: &CondensedTree, selected: &[bool]) -> Vec<Option<u32>> {
    let mut label_of: Vec<Option<u32>> = vec![None; tree.parent.len()];
    let mut next = 0;
    for c in 1..tree.parent.len() {
        label_of[c] = if selected[c] {
            next += 1;
            Some(next - 1)
        } else {
            label_of[tree.parent[c]]
        };
    }
    tree.point_cluster.iter().map(|&c| label_of[c]).collect()
}

/// Indices of a seeded uniform random subsample of at most `max_points` of `0..n`, ascending.
fn subsample(n: usize, max_points: usize, seed: u64) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..n).collect();
    if n <= max_points {
        return idx;
    }
    // Partial Fisher–Yates: the first max_points slots end up a uniform sample.
    let mut rng = SmallRng::seed_from_u64(seed);
    for i in 0..max_points {
        let j = rng.random_range(i..n);
        idx.swap(i, j);
    }
    idx.truncate(max_points);
    idx.sort_unstable();
    idx
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    fn params(min_cluster_size: usize, min_samples: usize) -> HdbscanParams {
        HdbscanParams { min_cluster_size, min_samples }
    }

    /// A standard normal sample (Box–Muller).
    fn gauss(rng: &mut SmallRng) -> f32 {
        let u1 = 1.0 - rng.random::<f32>(); // in (0, 1], so ln is finite
        let u2 = rng.random::<f32>();
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }

    /// Isotropic Gaussian blobs around `centers` with the given sizes and σ, one after the
    /// other; returns the points and each point's blob.
    fn blobs(rng: &mut SmallRng, centers: &[Vec<f32>], sizes: &[usize], sigma: &[f32]) -> (Vec<f32>, Vec<usize>) {
        let mut points = Vec::new();
        let mut truth = Vec::new();
        for (b, c) in centers.iter().enumerate() {
            for _ in 0..sizes[b] {
                points.extend(c.iter().map(|&x| x + sigma[b] * gauss(rng)));
                truth.push(b);
            }
        }
        (points, truth)
    }

    fn random_centers(rng: &mut SmallRng, count: usize, dim: usize, half_width: f32) -> Vec<Vec<f32>> {
        (0..count).map(|_| (0..dim).map(|_| (rng.random::<f32>() * 2.0 - 1.0) * half_width).collect()).collect()
    }

    /// Asserts that every point of each blob carries one common label and that the blobs'
    /// labels differ; returns them.
    fn blob_labels(labels: &[Option<u32>], truth: &[usize], blob_count: usize) -> Vec<u32> {
        let per_blob: Vec<u32> = (0..blob_count)
            .map(|b| {
                let set: BTreeSet<Option<u32>> = truth.iter().zip(labels).filter(|(&t, _)| t == b).map(|(_, &l)| l).collect();
                assert_eq!(set.len(), 1, "blob {b} has labels {set:?}");
                set.first().copied().flatten().unwrap_or_else(|| panic!("blob {b} is noise"))
            })
            .collect();
        assert_eq!(per_blob.iter().collect::<BTreeSet<_>>().len(), blob_count, "blob labels {per_blob:?}");
        per_blob
    }

    fn cluster_count(labels: &[Option<u32>]) -> usize {
        labels.iter().flatten().collect::<BTreeSet<_>>().len()
    }

    #[test]
    fn three_blobs_with_noise_in_16d() {
        let mut rng = SmallRng::seed_from_u64(7);
        let dim = 16;
        let centers = random_centers(&mut rng, 3, dim, 20.0);
        let (mut points, truth) = blobs(&mut rng, &centers, &[200, 80, 30], &[1.0; 3]);
        // Uniform noise in a box three times wider than the one holding the centres.
        let noise = 20;
        points.extend((0..noise * dim).map(|_| (rng.random::<f32>() * 2.0 - 1.0) * 60.0));
        let labels = hdbscan(&points, dim, &params(15, 5));
        assert_eq!(labels.len(), 330);
        assert_eq!(cluster_count(&labels), 3, "{labels:?}");
        blob_labels(&labels[..310], &truth, 3);
        let noise_as_noise = labels[310..].iter().filter(|l| l.is_none()).count();
        assert!(noise_as_noise >= 15, "only {noise_as_noise} of {noise} noise points are noise");
    }

    #[test]
    fn blobs_of_very_different_density() {
        let mut rng = SmallRng::seed_from_u64(11);
        let dim = 4;
        let centers = vec![vec![0.0; dim], vec![40.0, 0.0, 0.0, 0.0]];
        // σ 0.05 against σ 4: an 80× density ratio per axis.
        let (points, _) = blobs(&mut rng, &centers, &[300, 150], &[0.05, 4.0]);
        let labels = hdbscan(&points, dim, &params(20, 10));
        assert_eq!(cluster_count(&labels), 2, "{labels:?}");
        // The dense blob must be whole; outliers of the sparse one may be noise.
        let dense = labels[0];
        assert!(dense.is_some() && labels[..300].iter().all(|&l| l == dense), "{:?}", &labels[..300]);
        let sparse = labels[300..].iter().copied().find(|&l| l.is_some() && l != dense).flatten();
        let sparse = sparse.expect("no cluster in the sparse blob");
        let in_sparse = labels[300..].iter().filter(|&&l| l == Some(sparse)).count();
        assert!(in_sparse >= 140, "only {in_sparse} of 150 sparse-blob points in its cluster");
    }

    #[test]
    fn tiny_1d_two_groups() {
        let points = [0.0, 0.1, 0.2, 10.0, 10.1, 10.2];
        let expected = vec![Some(0), Some(0), Some(0), Some(1), Some(1), Some(1)];
        for mcs in [2, 3] {
            for ms in [1, 2, 3] {
                assert_eq!(hdbscan(&points, 1, &params(mcs, ms)), expected, "mcs {mcs}, ms {ms}");
            }
        }
        // Groups of 3 cannot be clusters of 4, and the root alone is never selected.
        assert_eq!(hdbscan(&points, 1, &params(4, 2)), vec![None; 6]);
    }

    #[test]
    fn core_distance_counts_the_point_itself() {
        let points = [0.0, 1.0, 3.0, 6.0];
        assert_eq!(core_distances_sq(&points, 1, 1), [0.0; 4]);
        assert_eq!(core_distances_sq(&points, 1, 2), [1.0, 1.0, 4.0, 9.0]);
        assert_eq!(core_distances_sq(&points, 1, 4), [36.0, 25.0, 9.0, 36.0]);
    }

    /// Hand-derived: points 0, 1 | 2.5, 3.5 | 20, 21 (exact in f32), single linkage
    /// (min_samples 1), min_cluster_size 2. Dendrogram: {0,1} {2,3} {4,5} at distance 1, then
    /// {0..3} at 1.5, then the root at 16.5. Condensed tree: root → c1 = {0..3}, c2 = {4,5} at
    /// λ 1/16.5; c1 → c3 = {0,1}, c4 = {2,3} at λ 2/3; every point falls out at λ 1.
    /// Stabilities: c3 = c4 = 2·(1 − 2/3) = 2/3, c2 = 2·(1 − 1/16.5), c1 = 4·(2/3 − 1/16.5)
    /// ≈ 2.42 > c3 + c4 = 4/3, so EOM keeps c1 and c2 and labels 0 0 0 0 1 1.
    #[test]
    fn condensed_tree_matches_hand_derivation() {
        let points = [0.0, 1.0, 2.5, 3.5, 20.0, 21.0];
        let n = 6;
        let core = core_distances_sq(&points, 1, 1);
        let merges = single_linkage(n, prim_mst(&points, 1, &core));
        let shape: Vec<_> = merges.iter().map(|m| (m.left, m.right, m.dist, m.size)).collect();
        assert_eq!(shape, [(0, 1, 1.0, 2), (2, 3, 1.0, 2), (4, 5, 1.0, 2), (6, 7, 1.5, 4), (9, 8, 16.5, 6)]);
        let tree = condense(n, &merges, 2);
        let (b0, b1) = (1.0 / 16.5, 2.0 / 3.0);
        let expected = CondensedTree {
            parent: vec![0, 0, 0, 1, 1],
            birth: vec![0.0, b0, b0, b1, b1],
            size: vec![6, 4, 2, 2, 2],
            point_cluster: vec![3, 3, 4, 4, 2, 2],
            point_lambda: vec![1.0; 6],
        };
        assert_eq!(tree, expected);
        let stability = stabilities(&tree);
        let expected_stability = [6.0 * b0, 4.0 * (b1 - b0), 2.0 * (1.0 - b0), 2.0 / 3.0, 2.0 / 3.0];
        for (s, e) in stability.iter().zip(expected_stability) {
            assert!((s - e).abs() < 1e-12, "stabilities {stability:?}, expected {expected_stability:?}");
        }
        assert_eq!(select_eom(&tree, &stability), [false, true, true, false, false]);
        let expected_labels = vec![Some(0), Some(0), Some(0), Some(0), Some(1), Some(1)];
        assert_eq!(hdbscan(&points, 1, &params(2, 1)), expected_labels);
    }

    /// The same shape with the middle gap widened (0, 1 | 5, 6 | 40, 41): c1 = {0..3} is born
    /// at λ 1/34 and splits at λ 1/4, c3 = c4 = 2·(1 − 1/4) = 1.5 each beat
    /// c1 = 4·(1/4 − 1/34) ≈ 0.88, so three clusters, numbered in tree order (c2, c3, c4).
    #[test]
    fn eom_prefers_long_lived_children() {
        let points = [0.0, 1.0, 5.0, 6.0, 40.0, 41.0];
        let labels = hdbscan(&points, 1, &params(2, 1));
        assert_eq!(labels, vec![Some(1), Some(1), Some(2), Some(2), Some(0), Some(0)]);
    }

    #[test]
    fn too_few_points_or_empty_input() {
        let p = params(5, 3);
        assert!(hdbscan(&[], 3, &p).is_empty());
        assert!(hdbscan(&[1.0, 2.0], 0, &p).is_empty());
        assert_eq!(hdbscan(&[1.0, 2.0, 3.0], 3, &p), vec![None]);
        let points: Vec<f32> = (0..8).map(|i| i as f32).collect();
        assert_eq!(hdbscan(&points, 1, &params(9, 3)), vec![None; 8]);
        // A trailing partial row is ignored.
        assert_eq!(hdbscan(&points[..7], 2, &p).len(), 3);
        assert!(hdbscan_subsampled(&[], 3, &p, 100, 1).is_empty());
        assert_eq!(hdbscan_subsampled(&points, 1, &params(9, 3), 100, 1), vec![None; 8]);
    }

    #[test]
    fn min_samples_clamped_and_duplicates() {
        let points = [0.0, 0.1, 0.2, 10.0, 10.1, 10.2];
        // min_samples 0 acts as 1, and anything above n as n (core distance = the farthest point).
        assert_eq!(hdbscan(&points, 1, &params(2, 0)), hdbscan(&points, 1, &params(2, 1)));
        assert_eq!(hdbscan(&points, 1, &params(2, 1000)), hdbscan(&points, 1, &params(2, 6)));
        assert_eq!(hdbscan(&points, 1, &params(2, 1000)).len(), 6);
        // Two groups of 10 identical points each: zero distances, λ = ∞, still two clusters.
        let mut dup = [1.0f32, 2.0].repeat(10);
        dup.extend([-3.0f32, 4.0].repeat(10));
        let labels = hdbscan(&dup, 2, &params(5, 3));
        let expected: Vec<_> = (0..20).map(|i| Some(u32::from(i >= 10))).collect();
        assert_eq!(labels, expected);
        // All points identical: a single cluster, which is not selectable, so all noise.
        assert_eq!(hdbscan(&[0.5f32; 30], 3, &params(3, 3)), vec![None; 10]);
    }

    #[test]
    fn non_finite_input_does_not_panic() {
        let mut points: Vec<f32> = (0..40).map(|i| (i % 20) as f32 * 0.1 + if i < 20 { 0.0 } else { 50.0 }).collect();
        points[3] = f32::NAN;
        points[30] = f32::INFINITY;
        assert_eq!(hdbscan(&points, 1, &params(5, 3)).len(), 40);
        assert_eq!(hdbscan_subsampled(&points, 1, &params(5, 3), 25, 3).len(), 40);
    }

    #[test]
    fn subsampled_20k_points_four_blobs() {
        let mut rng = SmallRng::seed_from_u64(3);
        let dim = 8;
        let centers = random_centers(&mut rng, 4, dim, 10.0);
        let (points, truth) = blobs(&mut rng, &centers, &[8000, 6000, 4000, 2000], &[0.5; 4]);
        let start = std::time::Instant::now();
        let labels = hdbscan_subsampled(&points, dim, &params(25, 10), 2000, 42);
        println!("hdbscan_subsampled: 20000 points, dim {dim}, max_points 2000: {:?}", start.elapsed());
        assert_eq!(labels.len(), 20000);
        assert!(labels.iter().all(Option::is_some));
        assert_eq!(cluster_count(&labels), 4);
        blob_labels(&labels, &truth, 4);
    }

    #[test]
    fn subsampled_gives_noise_points_the_nearest_cluster() {
        let mut points: Vec<f32> = (0..20).map(|i| i as f32 * 0.1).collect();
        points.extend((0..20).map(|i| 100.0 + i as f32 * 0.1));
        // Far outliers: they join only above the root split, so hdbscan calls them noise.
        points.extend([-200.0, 300.0]);
        let p = params(5, 3);
        let plain = hdbscan(&points, 1, &p);
        assert_eq!(&plain[40..], &[None, None]);
        let sub = hdbscan_subsampled(&points, 1, &p, 1000, 0);
        assert_eq!(&sub[..40], &plain[..40]);
        assert_eq!(sub[40], plain[0]);
        assert_eq!(sub[41], plain[20]);
        assert_ne!(plain[0], plain[20]);
    }

    #[test]
    fn deterministic_across_runs_and_thread_counts() {
        let mut rng = SmallRng::seed_from_u64(5);
        let dim = 6;
        let centers = random_centers(&mut rng, 3, dim, 8.0);
        let (mut points, _) = blobs(&mut rng, &centers, &[700, 500, 300], &[1.0, 0.7, 1.5]);
        points.extend((0..100 * dim).map(|_| (rng.random::<f32>() * 2.0 - 1.0) * 12.0));
        let p = params(10, 5);
        let first = hdbscan(&points, dim, &p);
        assert!(cluster_count(&first) >= 2);
        assert_eq!(hdbscan(&points, dim, &p), first);
        let single_thread = rayon::ThreadPoolBuilder::new().num_threads(1).build().map(|pool| pool.install(|| hdbscan(&points, dim, &p)));
        if let Ok(labels) = single_thread {
            assert_eq!(labels, first);
        }
        let sub = hdbscan_subsampled(&points, dim, &p, 600, 9);
        assert_eq!(hdbscan_subsampled(&points, dim, &p, 600, 9), sub);
    }
}
