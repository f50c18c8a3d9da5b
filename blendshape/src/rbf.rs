//! RBF cross-mapping (Deng et al. 2006; Song et al. 2011), the classic example-based
//! retargeting baseline: from `k` paired poses `(s_j, t_j)` (source weights, target weights that a
//! technical animator matched by hand), interpolate `t(s) = t̄ + Σ_j c_j φ(|s − s_j|)` with a
//! Gaussian kernel whose width is the mean distance between the example poses.

use crate::error::RigError;

/// A fitted RBF map from source weights to target weights.
#[derive(Debug, Clone, PartialEq)]
pub struct RbfMap {
    examples: Vec<Vec<f64>>,
    coefficients: Vec<Vec<f64>>,
    mean: Vec<f64>,
    width: f64,
}

/// The most paired poses [`RbfMap::fit`] takes (its solve is cubic in their number).
pub const MAX_EXAMPLES: usize = 2048;

impl RbfMap {
    /// Fits the map to paired poses. `regularization` (≥ 0) is added to the kernel matrix's
    /// diagonal (0 interpolates the examples exactly; a little smooths duplicates).
    pub fn fit(source: &[Vec<f32>], target: &[Vec<f32>], regularization: f64) -> Result<Self, RigError> {
        let k = source.len();
        if k == 0 || k != target.len() {
            return Err(RigError::Length { what: "paired poses", expected: k.max(1), found: target.len() });
        }
        if k > MAX_EXAMPLES {
            return Err(RigError::Shape {
                shape: "rbf".into(),
                message: format!("{k} paired poses: the fit solves a k × k system, at most {MAX_EXAMPLES}"),
            });
        }
        let (ds, dt) = (source[0].len(), target[0].len());
        if source.iter().any(|s| s.len() != ds) || target.iter().any(|t| t.len() != dt) {
            return Err(RigError::Shape {
                shape: "rbf".into(),
                message: "poses of different lengths".into(),
            });
        }
        if source.iter().chain(target).flatten().any(|v| !v.is_finite())
            || regularization.is_nan()
            || regularization < 0.0
            || regularization.is_infinite()
        {
            return Err(RigError::Shape {
                shape: "rbf".into(),
                message: "non-finite pose or regularization".into(),
            });
        }
        let examples: Vec<Vec<f64>> = source.iter().map(|s| s.iter().map(|&v| v as f64).collect()).collect();
        let distance =
            |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
        let mut total = 0.0;
        let mut pairs = 0;
        for i in 0..k {
            for j in i + 1..k {
                total += distance(&examples[i], &examples[j]);
                pairs += 1;
            }
        }
        let width = if pairs > 0 && total > 0.0 { total / pairs as f64 } else { 1.0 };
        let mean: Vec<f64> =
            (0..dt).map(|c| target.iter().map(|t| t[c] as f64).sum::<f64>() / k as f64).collect();
        // Φ c = t − t̄, one right-hand side per target channel.
        let mut phi = vec![vec![0.0; k]; k];
        for i in 0..k {
            for j in 0..k {
                phi[i][j] = kernel(distance(&examples[i], &examples[j]), width)
                    + if i == j { regularization } else { 0.0 };
            }
        }
        let rhs: Vec<Vec<f64>> =
            target.iter().map(|t| t.iter().zip(&mean).map(|(&v, m)| v as f64 - m).collect()).collect();
        let coefficients = solve(phi, rhs).ok_or_else(|| RigError::Shape {
            shape: "rbf".into(),
            message: "paired poses are degenerate (repeated source poses?): add regularization".into(),
        })?;
        Ok(Self { examples, coefficients, mean, width })
    }

    /// Maps one source pose.
    pub fn apply(&self, source: &[f32], target: &mut [f32]) {
        let s: Vec<f64> = source.iter().map(|&v| v as f64).collect();
        let mut out = self.mean.clone();
        for (example, c) in self.examples.iter().zip(&self.coefficients) {
            let d = example.iter().zip(&s).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
            let w = kernel(d, self.width);
            for (o, ci) in out.iter_mut().zip(c) {
                *o += w * ci;
            }
        }
        for (t, o) in target.iter_mut().zip(out) {
            *t = o as f32;
        }
    }
}

fn kernel(distance: f64, width: f64) -> f64 {
    (-(distance / width).powi(2)).exp()
}

/// Solves `a x = b` (b with several columns, row per equation) by Gaussian elimination with
/// partial pivoting; `None` if `a` is singular.
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<Vec<f64>>) -> Option<Vec<Vec<f64>>> {
    let n = a.len();
    for col in 0..n {
        let pivot = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        let (pivot_a, pivot_b) = (a[col].clone(), b[col].clone());
        for row in col + 1..n {
            let f = a[row][col] / pivot_a[col];
            if f == 0.0 {
                continue;
            }
            for (x, p) in a[row][col..].iter_mut().zip(&pivot_a[col..]) {
                *x -= f * p;
            }
            for (x, p) in b[row].iter_mut().zip(&pivot_b) {
                *x -= f * p;
            }
        }
    }
    for col in (0..n).rev() {
        for k in 0..b[col].len() {
            let mut v = b[col][k];
            for j in col + 1..n {
                v -= a[col][j] * b[j][k];
            }
            b[col][k] = v / a[col][col];
        }
    }
    Some(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_its_examples_and_is_smooth_between() {
        let source = vec![vec![0.0, 0.0], vec![1.0, 0.0], vec![0.0, 1.0], vec![1.0, 1.0]];
        let target = vec![vec![0.0], vec![0.5], vec![0.25], vec![0.75]];
        let map = RbfMap::fit(&source, &target, 0.0).unwrap();
        let mut out = [0.0];
        for (s, t) in source.iter().zip(&target) {
            map.apply(s, &mut out);
            assert!((out[0] - t[0]).abs() < 1e-5, "{s:?}: {} vs {}", out[0], t[0]);
        }
        map.apply(&[0.5, 0.5], &mut out);
        assert!(out[0] > 0.2 && out[0] < 0.55, "{}", out[0]);
    }

    #[test]
    fn degenerate_examples_are_an_error_unless_regularized() {
        let source = vec![vec![0.3, 0.3], vec![0.3, 0.3]];
        let target = vec![vec![0.0], vec![1.0]];
        assert!(RbfMap::fit(&source, &target, 0.0).is_err());
        assert!(RbfMap::fit(&source, &target, 1e-3).is_ok());
        assert!(RbfMap::fit(&source, &target[..1], 0.0).is_err());
    }

    #[test]
    fn solver_matches_a_known_system() {
        let a = vec![vec![2.0, 1.0, 0.0], vec![1.0, 3.0, 1.0], vec![0.0, 1.0, 4.0]];
        let x = [1.0, -2.0, 0.5];
        let b: Vec<Vec<f64>> =
            a.iter().map(|row| vec![row.iter().zip(&x).map(|(r, v)| r * v).sum()]).collect();
        let solved = solve(a, b).unwrap();
        for (s, v) in solved.iter().zip(&x) {
            assert!((s[0] - v).abs() < 1e-12);
        }
    }
}
