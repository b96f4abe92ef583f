//! The two predictors compared in `docs/prior.md`, over the same features and targets
//! ([`super::features`]):
//!
//! - **k nearest neighbours** (after Ahuja et al., "CoolMoves", 2021, which works from a few examples
//!   of each motion): the `k` database frames whose features are nearest, their targets blended with
//!   weights `1 / (distance + 1 mm)`. The search runs in the [`SEARCH_DIMS`] principal directions of
//!   the features (a search prunes well only in few dimensions; those directions keep nearly all
//!   of the features' variance), through the exact index of [`super::search`].
//! - **ridge regression**: targets as an affine function of the features, fitted by regularised
//!   least squares. Smooth and tiny, but one linear map cannot hold several motions at once.

use super::search::{Index, Query};
use nalgebra::{DMatrix, SymmetricEigen};
use std::num::NonZero;

/// Dimensions of the nearest-neighbour search (principal components of the features): a search
/// prunes well only in few dimensions, and 10 keep nearly all of the features' variance (figures in
/// `docs/prior.md`).
pub const SEARCH_DIMS: usize = 10;

/// Neighbours blended by default. More neighbours average over more of the database's ways of doing
/// the same thing with the head and hands, which is what the legs need, and smooth the jumps between
/// neighbours (jitter and foot skating fall with k); past 64 the walks, which the database knows
/// well, start to blur, and the blend's cost grows with k (the comparison of 16 to 128 is in
/// docs/prior.md, section f).
pub const DEFAULT_K: usize = 64;

/// Which predictor, with its parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ModelKind {
    /// `k` nearest neighbours.
    Knn { k: usize },
    /// Ridge regression with this regularisation, relative to the features' variance.
    Ridge { lambda: f64 },
}

impl ModelKind {
    pub fn describe(&self) -> String {
        match self {
            ModelKind::Knn { k } => format!("knn (k = {k})"),
            ModelKind::Ridge { lambda } => format!("ridge (lambda = {lambda})"),
        }
    }
}

impl Default for ModelKind {
    fn default() -> Self {
        ModelKind::Knn { k: DEFAULT_K }
    }
}

enum Fitted {
    Knn { index: Index<SEARCH_DIMS>, k: NonZero<usize>, targets: Vec<f32> },
    Ridge { weights: DMatrix<f64> },
}

/// A predictor fitted to one database (features `frames x dims`, targets `frames x len`).
pub struct Model {
    dims: usize,
    len: usize,
    mean: Vec<f64>,
    /// `SEARCH_DIMS x dims`, row-major: the principal directions (rows), zero rows when `dims` is
    /// smaller.
    basis: Vec<f64>,
    fitted: Fitted,
    pub kind: ModelKind,
}

impl Model {
    /// Fits `kind`. `features` and `targets` hold one row per database frame.
    pub fn fit(kind: ModelKind, features: &[f64], dims: usize, targets: Vec<f32>, len: usize) -> Result<Model, String> {
        let frames = features.len().checked_div(dims).unwrap_or(0);
        if frames == 0 || targets.len() != frames * len {
            return Err("the prior has no frame to learn from".into());
        }
        let mut mean = vec![0.0; dims];
        for row in features.chunks_exact(dims) {
            for (m, x) in mean.iter_mut().zip(row) {
                *m += x;
            }
        }
        mean.iter_mut().for_each(|m| *m /= frames as f64);
        let mut cov = DMatrix::<f64>::zeros(dims, dims);
        let mut centred = vec![0.0; dims];
        for row in features.chunks_exact(dims) {
            for (c, (x, m)) in centred.iter_mut().zip(row.iter().zip(&mean)) {
                *c = x - m;
            }
            for a in 0..dims {
                for b in a..dims {
                    cov[(a, b)] += centred[a] * centred[b];
                }
            }
        }
        for a in 0..dims {
            for b in 0..a {
                cov[(a, b)] = cov[(b, a)];
            }
        }
        let variance = (0..dims).map(|a| cov[(a, a)]).sum::<f64>() / (frames as f64 * dims as f64);
        let eig = SymmetricEigen::new(cov.clone());
        let mut order: Vec<usize> = (0..dims).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let mut basis = vec![0.0; SEARCH_DIMS * dims];
        for (r, &c) in order.iter().take(SEARCH_DIMS).enumerate() {
            for a in 0..dims {
                basis[r * dims + a] = eig.eigenvectors[(a, c)];
            }
        }
        let mut model = Model { dims, len, mean, basis, fitted: Fitted::Ridge { weights: DMatrix::zeros(0, 0) }, kind };
        model.fitted = match kind {
            ModelKind::Knn { k } => {
                let points: Vec<[f32; SEARCH_DIMS]> =
                    features.chunks_exact(dims).map(|row| model.project(row)).collect();
                Fitted::Knn {
                    index: Index::new(&points),
                    k: NonZero::new(k.clamp(1, frames)).unwrap_or(NonZero::<usize>::MIN),
                    targets,
                }
            }
            ModelKind::Ridge { lambda } => {
                // Normal equations with a bias column: (X^T X + l I) W = X^T Y; X^T X is the
                // covariance above (features centred), the bias row is the targets' mean.
                let mut a = cov;
                let reg = lambda.max(0.0) * variance.max(1e-12) * frames as f64;
                for d in 0..dims {
                    a[(d, d)] += reg;
                }
                let mut xty = DMatrix::<f64>::zeros(dims, len);
                let mut ymean = vec![0.0; len];
                for (row, y) in features.chunks_exact(dims).zip(targets.chunks_exact(len)) {
                    for (a_, (x, m)) in centred.iter_mut().zip(row.iter().zip(&model.mean)) {
                        *a_ = x - m;
                    }
                    for (e, &v) in y.iter().enumerate() {
                        ymean[e] += v as f64;
                        let v = v as f64;
                        for d in 0..dims {
                            xty[(d, e)] += centred[d] * v;
                        }
                    }
                }
                ymean.iter_mut().for_each(|m| *m /= frames as f64);
                let chol = a.cholesky().ok_or("the prior's features are degenerate (ridge fit failed)")?;
                let w = chol.solve(&xty);
                let mut weights = DMatrix::<f64>::zeros(dims + 1, len);
                weights.view_mut((0, 0), (dims, len)).copy_from(&w);
                for (e, m) in ymean.iter().enumerate() {
                    weights[(dims, e)] = *m;
                }
                Fitted::Ridge { weights }
            }
        };
        Ok(model)
    }

    fn project(&self, x: &[f64]) -> [f32; SEARCH_DIMS] {
        let mut z = [0f32; SEARCH_DIMS];
        for (r, zr) in z.iter_mut().enumerate() {
            let row = &self.basis[r * self.dims..(r + 1) * self.dims];
            *zr = row.iter().zip(x.iter().zip(&self.mean)).map(|(b, (x, m))| b * (x - m)).sum::<f64>() as f32;
        }
        z
    }

    /// The targets predicted for features `x`, into `out` (`len` values). Returns the distance to the
    /// nearest database frame in the search space (metres; 0 for ridge), a measure of how familiar
    /// the motion is. `query` is the caller's search state, kept from one frame to the next.
    pub fn predict(&self, x: &[f64], out: &mut [f64], query: &mut Query) -> f64 {
        out.iter_mut().for_each(|v| *v = 0.0);
        match &self.fitted {
            Fitted::Knn { index, k, targets } => {
                let z = self.project(x);
                let found = index.nearest(&z, k.get(), query);
                let mut total = 0.0;
                for &(d2, item) in found {
                    let w = 1.0 / ((d2.max(0.0) as f64).sqrt() + 1e-3);
                    total += w;
                    let row = &targets[item as usize * self.len..(item as usize + 1) * self.len];
                    for (o, &v) in out.iter_mut().zip(row) {
                        *o += w * v as f64;
                    }
                }
                if total > 0.0 {
                    out.iter_mut().for_each(|v| *v /= total);
                }
                found.first().map_or(0.0, |n| (n.0.max(0.0) as f64).sqrt())
            }
            Fitted::Ridge { weights } => {
                for (e, o) in out.iter_mut().enumerate() {
                    let mut s = weights[(self.dims, e)];
                    for d in 0..self.dims {
                        s += weights[(d, e)] * (x[d] - self.mean[d]);
                    }
                    *o = s;
                }
                0.0
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Targets that are a known function of 2-D features: both models must recover it where the
    /// data is dense, and k-NN must return a stored target exactly at a stored feature with k = 1.
    #[test]
    fn both_models_learn_a_known_map() {
        let mut features = Vec::new();
        let mut targets = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let (x, y) = (i as f64 * 0.025, j as f64 * 0.025);
                features.extend_from_slice(&[x, y]);
                targets.extend_from_slice(&[(2.0 * x - y + 0.5) as f32, (x + 3.0 * y) as f32]);
            }
        }
        let ridge = Model::fit(ModelKind::Ridge { lambda: 1e-9 }, &features, 2, targets.clone(), 2).expect("fit");
        let mut out = [0.0; 2];
        let mut query = Query::default();
        ridge.predict(&[0.3, 0.7], &mut out, &mut query);
        assert!((out[0] - (0.6 - 0.7 + 0.5)).abs() < 1e-4 && (out[1] - (0.3 + 2.1)).abs() < 1e-4, "{out:?}");
        let knn1 = Model::fit(ModelKind::Knn { k: 1 }, &features, 2, targets.clone(), 2).expect("fit");
        let d = knn1.predict(&[0.5, 0.25], &mut out, &mut query);
        assert!(d < 1e-6 && (out[0] - 1.25).abs() < 1e-5 && (out[1] - 1.25).abs() < 1e-5, "{out:?} {d}");
        let knn8 = Model::fit(ModelKind::Knn { k: 8 }, &features, 2, targets, 2).expect("fit");
        knn8.predict(&[0.5125, 0.2625], &mut out, &mut query);
        assert!((out[0] - (1.025 - 0.2625 + 0.5)).abs() < 0.02, "{out:?}");
    }

    #[test]
    fn an_empty_database_is_an_error() {
        assert!(Model::fit(ModelKind::default(), &[], 3, Vec::new(), 2).is_err());
    }
}
