//! Principal components of 16-d features (for the PCA view of instance features).

/// Mean and the three leading principal directions (unit rows) of `features`, by Jacobi
/// eigen-decomposition of the 16×16 covariance.
pub fn principal_components(features: &[[f32; 16]]) -> ([f32; 16], [[f32; 16]; 3]) {
    const N: usize = 16;
    let count = features.len().max(1) as f64;
    let mut mean = [0.0f64; N];
    for f in features {
        for c in 0..N {
            mean[c] += f[c] as f64 / count;
        }
    }
    let mut cov = [[0.0f64; N]; N];
    for f in features {
        for i in 0..N {
            let di = f[i] as f64 - mean[i];
            for j in 0..N {
                cov[i][j] += di * (f[j] as f64 - mean[j]) / count;
            }
        }
    }
    let mut vectors = [[0.0f64; N]; N];
    for (i, row) in vectors.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    // Cyclic Jacobi sweeps; vectors[k] holds eigenvector k (as a row).
    for _ in 0..50 {
        let off: f64 = (0..N).flat_map(|i| (0..N).filter(move |&j| j != i).map(move |j| (i, j))).map(|(i, j)| cov[i][j] * cov[i][j]).sum();
        if off < 1e-24 {
            break;
        }
        for p in 0..N {
            for q in p + 1..N {
                if cov[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (cov[q][q] - cov[p][p]) / (2.0 * cov[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..N {
                    let (akp, akq) = (cov[k][p], cov[k][q]);
                    cov[k][p] = c * akp - s * akq;
                    cov[k][q] = s * akp + c * akq;
                }
                for k in 0..N {
                    let (apk, aqk) = (cov[p][k], cov[q][k]);
                    cov[p][k] = c * apk - s * aqk;
                    cov[q][k] = s * apk + c * aqk;
                }
                for k in 0..N {
                    let (vp, vq) = (vectors[p][k], vectors[q][k]);
                    vectors[p][k] = c * vp - s * vq;
                    vectors[q][k] = s * vp + c * vq;
                }
            }
        }
    }
    let mut order: Vec<usize> = (0..N).collect();
    order.sort_by(|&a, &b| cov[b][b].partial_cmp(&cov[a][a]).unwrap_or(std::cmp::Ordering::Equal));
    let basis = std::array::from_fn(|a| std::array::from_fn(|c| vectors[order[a]][c] as f32));
    (mean.map(|m| m as f32), basis)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_dominant_directions() {
        // Variance 9 along axis 3, 4 along axis 7, 1 along axis 0, nothing elsewhere.
        let mut feats = Vec::new();
        for i in 0..200 {
            let t = (i as f32 / 200.0 * std::f32::consts::TAU).sin();
            let u = (i as f32 / 200.0 * 3.0 * std::f32::consts::TAU).cos();
            let w = (i as f32 / 200.0 * 5.0 * std::f32::consts::TAU).sin();
            let mut f = [0.5f32; 16];
            f[3] += 3.0 * t;
            f[7] += 2.0 * u;
            f[0] += w;
            feats.push(f);
        }
        let (mean, basis) = principal_components(&feats);
        assert!((mean[5] - 0.5).abs() < 1e-5);
        for (a, axis) in [(0usize, 3usize), (1, 7), (2, 0)] {
            assert!(basis[a][axis].abs() > 0.999, "component {a}: {:?}", basis[a]);
        }
    }
}
