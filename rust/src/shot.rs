//! SHOT descriptors (Signature of Histograms of OrienTations) for every vertex of a mesh.
//!
//! Follows Tombari, Salti & Di Stefano, "Unique Signatures of Histograms for Local Surface
//! Description" (ECCV 2010). For each vertex `p` the support is every mesh vertex within the
//! Euclidean radius `R` (kd-tree query). A local reference frame comes from the eigenvectors
//! of the distance-weighted covariance `M = Σ (R - dᵢ)(pᵢ - p)(pᵢ - p)ᵀ / Σ (R - dᵢ)`; the
//! support sphere is split into 32 volumes (8 azimuth × 2 elevation × 2 radial, radial split
//! at `R/2`), and each volume holds a histogram of `n_bins + 1` bins over `cos θᵢ = nᵢ · z`,
//! the angle between a support normal and the frame's z axis. Counts are spread over
//! neighbouring cosine bins and volumes by quadrilinear interpolation and the concatenated
//! histograms are scaled to unit L2 norm: `32 × (n_bins + 1)` values (352 for 10 bins, 544
//! for 16, the PCL convention).
//!
//! Choices where the paper leaves room (all invariant to rigid motions and vertex order):
//!
//! * **z sign** from the mesh normals: z is flipped so that `Σ (R - dᵢ) nᵢ · z ≥ 0` over the
//!   support (centre included, weight `R`). The paper's majority vote on `(pᵢ - p) · z` is
//!   unreliable on nearly flat patches, where those products are all close to zero; it is only
//!   the fallback when the normal sum is exactly zero. Like the paper's, the descriptor is not
//!   invariant to reflections.
//! * **x sign** as in the paper: the majority of `(pᵢ - p) · x` is made non-negative, counting
//!   only strictly positive and strictly negative products; a tie is broken by the sign of the
//!   weighted first moment `Σ (R - dᵢ)(pᵢ - p) · x`. Then `y = z × x` (right-handed).
//! * **Cosine bins**: `t = (1 + cos θ)/2 · n_bins ∈ [0, n_bins]`; the `n_bins + 1` bin centres
//!   sit at `t = 0, 1, …, n_bins` and a count is split linearly between the two centres that
//!   bracket `t` (no wrap-around; PCL's modulo wrap from the top bin to bin 0 is not copied).
//! * **Volumes**: azimuth `φ = atan2(y, x)` in 8 sectors of 45° counter-clockwise from +x,
//!   linear interpolation between sector centres (circular); elevation in 2 hemispheres
//!   (`z < 0`, `z > 0`), linear in the elevation angle between the centres at ∓45°, clamped
//!   beyond; radius in 2 shells, linear between the centres `R/4` and `3R/4`, clamped beyond.
//!   Interpolation is a true tensor product: each support point adds weight
//!   `w_cos · w_azimuth · w_elevation · w_radius` to each of 16 bins, so it contributes exactly
//!   1 in total (PCL instead sums four separate one-dimensional interpolations).
//! * **Angles** come from a polynomial `atan` (error below 1e-11 of a quarter turn) rather than
//!   `f64::atan2`, which dominated the run time.
//! * **Layout**: descriptor index `volume · (n_bins + 1) + cos_bin`, with
//!   `volume = 4 · azimuth_sector + 2 · radial_shell + hemisphere` (shell 1 = outer,
//!   hemisphere 1 = `z > 0`).
//! * The vertex itself (and any vertex at the same position) is left out of the histogram,
//!   where its direction is undefined; vertices with fewer than [`MIN_SUPPORT`] other support
//!   vertices get an all-zero descriptor and are listed in [`ShotResult::sparse_support`].

use crate::mesh::Mesh;
use glam::DVec3;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

/// Fewest support vertices (other than the vertex itself) for a descriptor to be computed.
pub const MIN_SUPPORT: usize = 5;

/// Most cosine bins [`ShotParams::n_bins`] may ask for.
pub const MAX_BINS: usize = 1024;

/// Number of spatial volumes: 8 azimuth sectors × 2 hemispheres × 2 radial shells.
const N_VOLUMES: usize = 32;

/// Parameters of [`shot`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShotParams {
    /// Support radius `R`, absolute, in mesh units (for example metres). Must be finite, > 0.
    pub radius: f64,
    /// Number of cosine bins in PCL's convention: each volume's histogram has `n_bins + 1`
    /// bins (10 → 352-d descriptors, 16 → 544-d). Must be in `1..=MAX_BINS`.
    pub n_bins: usize,
}

impl ShotParams {
    /// The descriptor length these parameters give, `32 · (n_bins + 1)`.
    pub fn dim(&self) -> usize {
        shot_dim(self.n_bins)
    }

    fn check(&self) -> Result<(), ShotError> {
        if !(self.radius.is_finite() && self.radius > 0.0) {
            return Err(ShotError::InvalidRadius(self.radius));
        }
        if self.n_bins == 0 || self.n_bins > MAX_BINS {
            return Err(ShotError::InvalidBins(self.n_bins));
        }
        Ok(())
    }
}

/// Why [`shot`] refused to run.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ShotError {
    /// The support radius is zero, negative, NaN or infinite.
    #[error("SHOT support radius must be finite and positive, got {0}")]
    InvalidRadius(f64),
    /// `n_bins` is zero or above [`MAX_BINS`].
    #[error("SHOT n_bins must be in 1..={MAX_BINS}, got {0}")]
    InvalidBins(usize),
    /// A vertex coordinate is NaN or infinite (index: the first such vertex).
    #[error("vertex {0} has a NaN or infinite coordinate")]
    NonFiniteVertex(usize),
    /// The kd-tree over the vertices could not be built.
    #[error("could not build the kd-tree over the vertices: {0}")]
    KdTree(String),
}

/// Descriptors of every vertex, from [`shot`].
#[derive(Clone, Debug, PartialEq)]
pub struct ShotResult {
    /// Row-major `(V, dim)`: row `v` is the descriptor of vertex `v`, unit L2 norm, or all
    /// zeros for the vertices in `sparse_support`. Unitless.
    pub descriptors: Vec<f32>,
    /// Descriptor length, `shot_dim(n_bins)`.
    pub dim: usize,
    /// Vertices, ascending, whose descriptor is all zeros because their support holds fewer
    /// than [`MIN_SUPPORT`] other vertices (or, not seen on a valid mesh, has no usable
    /// geometry at all).
    pub sparse_support: Vec<u32>,
}

impl ShotResult {
    /// Number of vertices (rows).
    pub fn n_vertices(&self) -> usize {
        self.descriptors.len().checked_div(self.dim).unwrap_or(0)
    }

    /// The descriptor of vertex `v`, `dim` values.
    pub fn row(&self, v: usize) -> &[f32] {
        &self.descriptors[v * self.dim..(v + 1) * self.dim]
    }
}

/// Descriptor length for `n_bins` cosine bins: `32 · (n_bins + 1)`.
pub fn shot_dim(n_bins: usize) -> usize {
    N_VOLUMES * (n_bins + 1)
}

/// SHOT descriptors of all vertices of `mesh`, computed in parallel.
///
/// Support points are the mesh vertices within `params.radius` (Euclidean, inclusive) and
/// their normals are [`Mesh::vertex_normals`]. Returns `(V, shot_dim(n_bins))` descriptors;
/// see the module documentation for the frame, binning and interpolation.
pub fn shot(mesh: &Mesh, params: &ShotParams) -> Result<ShotResult, ShotError> {
    params.check()?;
    let n = mesh.n_vertices();
    let dim = params.dim();
    if let Some(i) = mesh.vertices.iter().position(|v| !v.is_finite()) {
        return Err(ShotError::NonFiniteVertex(i));
    }
    if n == 0 {
        return Ok(ShotResult {
            descriptors: Vec::new(),
            dim,
            sparse_support: Vec::new(),
        });
    }
    let normals = mesh.vertex_normals();
    let coords: Vec<[f64; 3]> = mesh.vertices.iter().map(|v| v.to_array()).collect();
    let tree: ImmutableKdTree<f64, 3> =
        ImmutableKdTree::new_from_slice(&coords).map_err(|e| ShotError::KdTree(e.to_string()))?;
    let support = Support {
        points: &mesh.vertices,
        normals: &normals,
        radius: params.radius,
        n_bins: params.n_bins,
    };
    let r2 = params.radius * params.radius;

    let mut descriptors = vec![0.0f32; n * dim];
    let mut valid = vec![false; n];
    descriptors
        .par_chunks_mut(dim)
        .zip(valid.par_iter_mut())
        .enumerate()
        .for_each_init(
            || {
                let scratch = tree.create_scratch::<SquaredEuclidean<f64>>();
                (Vec::<Neighbour>::with_capacity(512), vec![0.0f64; dim], scratch)
            },
            |(nbrs, hist, scratch), (i, (out, ok))| {
                nbrs.clear();
                tree.query(&coords[i])
                    .within::<SquaredEuclidean<f64>>(r2)
                    .unsorted()
                    .with_scratch(scratch)
                    .visit(|hit| support.push(i, hit.item as usize, nbrs));
                *ok = support.describe(i, nbrs, hist, out);
            },
        );
    let sparse_support = valid
        .iter()
        .enumerate()
        .filter(|(_, &ok)| !ok)
        .map(|(i, _)| i as u32)
        .collect();
    Ok(ShotResult {
        descriptors,
        dim,
        sparse_support,
    })
}

/// A local reference frame: orthonormal, right-handed (`y = z × x`).
#[derive(Clone, Copy, Debug)]
struct Frame {
    x: DVec3,
    y: DVec3,
    z: DVec3,
}

/// One support point as seen from the centre vertex.
#[derive(Clone, Copy, Debug)]
struct Neighbour {
    /// Offset from the centre, `pᵢ - p`, mesh units.
    v: DVec3,
    /// Distance `|pᵢ - p|`, mesh units.
    d: f64,
    /// Unit normal at `pᵢ`.
    n: DVec3,
}

/// Everything a vertex's descriptor reads, shared by all threads.
struct Support<'a> {
    points: &'a [DVec3],
    normals: &'a [DVec3],
    radius: f64,
    n_bins: usize,
}

impl Support<'_> {
    /// Append vertex `j` to the support of vertex `i` unless it sits at the centre itself
    /// (distance at most `1e-10 R`), where its direction is undefined.
    #[inline]
    fn push(&self, i: usize, j: usize, nbrs: &mut Vec<Neighbour>) {
        let v = self.points[j] - self.points[i];
        let d = v.length();
        if d > 1e-10 * self.radius {
            nbrs.push(Neighbour {
                v,
                d,
                n: self.normals[j],
            });
        }
    }

    /// Write the unit-norm descriptor of vertex `i` into `out` (which must hold zeros), given
    /// its support `nbrs` (centre excluded). `hist` is scratch of length `dim`. Returns false,
    /// leaving `out` zero, when the support is too sparse or degenerate.
    fn describe(&self, i: usize, nbrs: &[Neighbour], hist: &mut [f64], out: &mut [f32]) -> bool {
        let Some(frame) = self.frame(i, nbrs) else {
            return false;
        };
        self.accumulate(nbrs, &frame, hist);
        let norm = hist.iter().map(|h| h * h).sum::<f64>().sqrt();
        if norm <= 0.0 || !norm.is_finite() {
            return false;
        }
        let inv = 1.0 / norm;
        for (o, h) in out.iter_mut().zip(hist.iter()) {
            *o = (h * inv) as f32;
        }
        true
    }

    /// The local reference frame of vertex `i` from its support `nbrs` (centre excluded), or
    /// `None` when it has fewer than [`MIN_SUPPORT`] points or the covariance vanishes.
    fn frame(&self, i: usize, nbrs: &[Neighbour]) -> Option<Frame> {
        if nbrs.len() < MIN_SUPPORT {
            return None;
        }
        let r = self.radius;
        // Weighted covariance about the centre (not about the centroid), upper triangle. The
        // centre itself adds weight R and nothing else.
        let (mut xx, mut xy, mut xz, mut yy, mut yz, mut zz) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let mut wsum = r;
        for nb in nbrs {
            let w = (r - nb.d).max(0.0);
            let v = nb.v;
            xx += w * v.x * v.x;
            xy += w * v.x * v.y;
            xz += w * v.x * v.z;
            yy += w * v.y * v.y;
            yz += w * v.y * v.z;
            zz += w * v.z * v.z;
            wsum += w;
        }
        let m = [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]].map(|row| row.map(|c| c / wsum));
        let (vals, vecs) = sym_eigen3(m);
        if vals[2].is_nan() || vals[2] <= 0.0 {
            return None;
        }
        let mut x = vecs[2];
        let mut z = vecs[0];

        let (mut pos_x, mut neg_x, mut pos_z, mut neg_z) = (0usize, 0usize, 0usize, 0usize);
        let (mut moment_x, mut moment_z) = (0.0, 0.0);
        let mut normal_z = r * self.normals[i].dot(z);
        for nb in nbrs {
            let w = (r - nb.d).max(0.0);
            let (tx, tz) = (nb.v.dot(x), nb.v.dot(z));
            pos_x += (tx > 0.0) as usize;
            neg_x += (tx < 0.0) as usize;
            pos_z += (tz > 0.0) as usize;
            neg_z += (tz < 0.0) as usize;
            moment_x += w * tx;
            moment_z += w * tz;
            normal_z += w * nb.n.dot(z);
        }
        // x: majority of the projections, ties broken by the weighted first moment.
        if neg_x > pos_x || (neg_x == pos_x && moment_x < 0.0) {
            x = -x;
        }
        // z: along the weighted sum of the normals; the paper's majority vote only when that
        // sum is exactly zero.
        let flip_z = if normal_z != 0.0 {
            normal_z < 0.0
        } else {
            neg_z > pos_z || (neg_z == pos_z && moment_z < 0.0)
        };
        if flip_z {
            z = -z;
        }
        let x = (x - z * x.dot(z)).normalize();
        let y = z.cross(x);
        Some(Frame { x, y, z })
    }

    /// Raw histograms (zeroed first) of the support `nbrs` in `frame`: each point adds total
    /// weight 1, spread over 2 cosine bins × 2 azimuth sectors × 2 shells × 2 hemispheres.
    fn accumulate(&self, nbrs: &[Neighbour], f: &Frame, hist: &mut [f64]) {
        hist.fill(0.0);
        let nb = self.n_bins;
        let stride = nb + 1;
        let nbf = nb as f64;
        let nb_top = nb as i32 - 1; // n_bins <= MAX_BINS
        let inv_r = 1.0 / self.radius;
        for s in nbrs {
            let (lx, ly, lz) = (s.v.dot(f.x), s.v.dot(f.y), s.v.dot(f.z));

            // Cosine bin: centres at t = 0..=nb.
            let c = s.n.dot(f.z).clamp(-1.0, 1.0);
            let t = 0.5 * (1.0 + c) * nbf;
            let c0 = (t as i32).min(nb_top);
            let fc = t - c0 as f64;
            let c0 = c0 as usize;

            // Radial shell: centres at R/4 and 3R/4.
            let wr1 = (2.0 * s.d * inv_r - 0.5).clamp(0.0, 1.0);
            // Hemisphere: centres at elevation -45° and +45°, i.e. ∓1/2 in quarter turns;
            // beyond them the weight is clamped, so the angle is only needed for |lz| < ρ.
            let (alz, rho) = (lz.abs(), (lx * lx + ly * ly).sqrt());
            let we1 = if alz < rho {
                let e = atan_ratio_quarter_turns(alz, rho);
                if lz < 0.0 {
                    0.5 - e
                } else {
                    0.5 + e
                }
            } else if lz > 0.0 {
                1.0
            } else {
                0.0
            };
            // Azimuth sector: centres at 22.5° + 45° k (k + 1/2 in units of 45°), circular.
            // The shift by 8 keeps u positive, so truncation is the floor.
            let u = 2.0 * atan2_quarter_turns(ly, lx) + 7.5;
            let k = u as i32;
            let wa1 = u - k as f64;
            let a0 = (k & 7) as usize;
            let a1 = (a0 + 1) & 7;

            let wc = [1.0 - fc, fc];
            for (a, wa) in [(a0, 1.0 - wa1), (a1, wa1)] {
                for (shell, wr) in [(0, 1.0 - wr1), (1, wr1)] {
                    let war = wa * wr;
                    let base = (4 * a + 2 * shell) * stride + c0;
                    let (lo, hi) = (war * (1.0 - we1), war * we1);
                    hist[base] += lo * wc[0];
                    hist[base + 1] += lo * wc[1];
                    hist[base + stride] += hi * wc[0];
                    hist[base + stride + 1] += hi * wc[1];
                }
            }
        }
    }
}

/// `atan2(y, x)` in quarter turns (units of 90°), in `[-2, 2]`, absolute error below 1e-11
/// (the negative x axis may come out as either `2` or `-2`). Zero for the origin.
#[inline]
fn atan2_quarter_turns(y: f64, x: f64) -> f64 {
    let (ax, ay) = (x.abs(), y.abs());
    let steep = ay > ax;
    let (lo, hi) = if steep { (ax, ay) } else { (ay, ax) };
    if hi == 0.0 {
        return 0.0;
    }
    let mut a = atan_ratio_quarter_turns(lo, hi);
    if steep {
        a = 1.0 - a;
    }
    if x < 0.0 {
        a = 2.0 - a;
    }
    if y < 0.0 {
        -a
    } else {
        a
    }
}

/// `atan(lo / hi)` in quarter turns, in `[0, 1/2]`, for `0 ≤ lo ≤ hi`, `hi > 0`.
///
/// Above `tan(π/8)` the identity `atan q = π/4 + atan((q - 1)/(q + 1))` brings the argument
/// into `|x| ≤ tan(π/8)`, where `atan x = x · P(x²)` with `P` of degree 6 ([`ATAN_POLY`]).
#[inline]
fn atan_ratio_quarter_turns(lo: f64, hi: f64) -> f64 {
    const TAN_PI_8: f64 = 0.414_213_562_373_095_03;
    let (num, den, base) = if lo > TAN_PI_8 * hi {
        (lo - hi, lo + hi, 0.5)
    } else {
        (lo, hi, 0.0)
    };
    let x = num / den;
    let s = x * x;
    let (s2, c) = (s * s, &ATAN_POLY);
    // Estrin's scheme: shorter dependency chains than Horner's.
    let p = (c[0] + c[1] * s) + s2 * ((c[2] + c[3] * s) + s2 * ((c[4] + c[5] * s) + s2 * c[6]));
    base + x * p
}

/// Monomial coefficients (in `s = x²`) of `atan(√s) / √s · 2/π` on `s ∈ [0, (√2 - 1)²]`: the
/// degree-6 Chebyshev interpolant, converted exactly. Maximum error of `x · P(x²)`: 5e-12.
const ATAN_POLY: [f64; 7] = [
    0.6366197723542935,
    -0.21220658311494273,
    0.1273232280768371,
    -0.09091973922535923,
    0.07028953257871963,
    -0.05385235498369581,
    0.03000385994269778,
];

/// Eigen-decomposition of a symmetric 3×3 matrix by cyclic Jacobi rotations.
///
/// Returns the eigenvalues in ascending order and the matching unit eigenvectors, which form
/// an orthonormal basis (also for repeated eigenvalues, where the basis of the eigenspace is
/// arbitrary). Only the upper triangle of `m` is read.
fn sym_eigen3(m: [[f64; 3]; 3]) -> ([f64; 3], [DVec3; 3]) {
    let mut a = m;
    a[1][0] = a[0][1];
    a[2][0] = a[0][2];
    a[2][1] = a[1][2];
    // Columns of v are the eigenvectors.
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let scale = a.iter().flatten().map(|c| c * c).sum::<f64>().sqrt();
    if scale > 0.0 && scale.is_finite() {
        let tol = (1e-3 * f64::EPSILON * scale).powi(2);
        for _sweep in 0..64 {
            let off = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
            if off <= tol {
                break;
            }
            for (p, q) in [(0, 1), (0, 2), (1, 2)] {
                let apq = a[p][q];
                if apq.abs() <= f64::MIN_POSITIVE * scale {
                    continue;
                }
                // Rotation J (c on the diagonal, s at (p,q), -s at (q,p)) with (JᵀAJ)_pq = 0:
                // t = tan of the smaller of the two solution angles.
                let theta = (a[q][q] - a[p][p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + theta.hypot(1.0));
                let c = 1.0 / t.hypot(1.0);
                let s = t * c;
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (rp, rq) = (a[p], a[q]);
                a[p] = std::array::from_fn(|k| c * rp[k] - s * rq[k]);
                a[q] = std::array::from_fn(|k| s * rp[k] + c * rq[k]);
                a[p][q] = 0.0;
                a[q][p] = 0.0;
                for row in v.iter_mut() {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| a[i][i].total_cmp(&a[j][j]));
    let vals = order.map(|k| a[k][k]);
    let vecs = order.map(|k| DVec3::new(v[0][k], v[1][k], v[2][k]).normalize());
    (vals, vecs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Accept;
    use glam::DQuat;
    use std::collections::HashMap;

    /// Raw vertex (V, 3) and face (F, 3) arrays, as [`Mesh::new`] takes them.
    type RawMesh = (Vec<[f64; 3]>, Vec<[i64; 3]>);

    /// SplitMix64: a small deterministic generator for the tests.
    struct Rng(u64);

    impl Rng {
        fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
        /// Uniform in [0, 1).
        fn uniform(&mut self) -> f64 {
            (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
        }
        /// Uniform in [-1, 1).
        fn signed(&mut self) -> f64 {
            2.0 * self.uniform() - 1.0
        }
        fn rotation(&mut self) -> DQuat {
            loop {
                let q = [self.signed(), self.signed(), self.signed(), self.signed()];
                let n2: f64 = q.iter().map(|c| c * c).sum();
                if n2 > 0.01 && n2 <= 1.0 {
                    return DQuat::from_xyzw(q[0], q[1], q[2], q[3]).normalize();
                }
            }
        }
    }

    /// A unit icosphere (outward winding) after `levels` 1:4 subdivisions.
    fn icosphere(levels: usize) -> (Vec<DVec3>, Vec<[u32; 3]>) {
        let g = (1.0 + 5f64.sqrt()) / 2.0;
        let mut v: Vec<DVec3> = [
            [-1.0, g, 0.0],
            [1.0, g, 0.0],
            [-1.0, -g, 0.0],
            [1.0, -g, 0.0],
            [0.0, -1.0, g],
            [0.0, 1.0, g],
            [0.0, -1.0, -g],
            [0.0, 1.0, -g],
            [g, 0.0, -1.0],
            [g, 0.0, 1.0],
            [-g, 0.0, -1.0],
            [-g, 0.0, 1.0],
        ]
        .iter()
        .map(|c| DVec3::from_array(*c).normalize())
        .collect();
        let mut f: Vec<[u32; 3]> = vec![
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        for _ in 0..levels {
            let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
            let mut nf = Vec::with_capacity(f.len() * 4);
            for &[a, b, c] in &f {
                let mut m = |i: u32, j: u32| {
                    *mid.entry((i.min(j), i.max(j))).or_insert_with(|| {
                        v.push(((v[i as usize] + v[j as usize]) * 0.5).normalize());
                        (v.len() - 1) as u32
                    })
                };
                let (ab, bc, ca) = (m(a, b), m(b, c), m(c, a));
                nf.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
            }
            f = nf;
        }
        // Make the winding outward (the sphere is convex).
        for t in f.iter_mut() {
            let [a, b, c] = t.map(|i| v[i as usize]);
            if (b - a).cross(c - a).dot(a + b + c) < 0.0 {
                t.swap(1, 2);
            }
        }
        (v, f)
    }

    /// A smooth, generic closed surface: an ellipsoid with three distinct axes, a Gaussian
    /// bump and a small deterministic radial jitter (so no local frame is symmetric).
    fn bumpy_ellipsoid(levels: usize, seed: u64) -> RawMesh {
        let (v, f) = icosphere(levels);
        let mut rng = Rng(seed);
        let bump_at = DVec3::new(0.3, 0.5, 0.8).normalize();
        let verts = v
            .iter()
            .map(|u| {
                let bump = 0.25 * (-(*u - bump_at).length_squared() / 0.15).exp();
                let jitter = 1.0 + 0.004 * rng.signed();
                let s = (1.0 + bump) * jitter;
                [1.0 * u.x * s, 0.7 * u.y * s, 0.45 * u.z * s]
            })
            .collect();
        let faces = f.iter().map(|t| t.map(|i| i as i64)).collect();
        (verts, faces)
    }

    fn mesh_of(v: &[[f64; 3]], f: &[[i64; 3]]) -> Mesh {
        Mesh::new(v, f, Accept::default()).unwrap()
    }

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn dims_follow_pcl_convention() {
        assert_eq!(shot_dim(10), 352);
        assert_eq!(shot_dim(16), 544);
        let (v, f) = bumpy_ellipsoid(2, 1);
        let mesh = mesh_of(&v, &f);
        for (n_bins, dim) in [(10, 352), (16, 544)] {
            let r = shot(&mesh, &ShotParams { radius: 0.4, n_bins }).unwrap();
            assert_eq!(r.dim, dim);
            assert_eq!(r.descriptors.len(), mesh.n_vertices() * dim);
            assert_eq!(r.n_vertices(), mesh.n_vertices());
        }
    }

    #[test]
    fn bad_params_are_errors() {
        let (v, f) = bumpy_ellipsoid(1, 1);
        let mesh = mesh_of(&v, &f);
        for radius in [0.0, -1.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let e = shot(&mesh, &ShotParams { radius, n_bins: 10 }).unwrap_err();
            assert!(matches!(e, ShotError::InvalidRadius(_)), "{e}");
        }
        let e = shot(
            &mesh,
            &ShotParams {
                radius: 0.3,
                n_bins: 0,
            },
        )
        .unwrap_err();
        assert_eq!(e, ShotError::InvalidBins(0));
        let e = shot(
            &mesh,
            &ShotParams {
                radius: 0.3,
                n_bins: MAX_BINS + 1,
            },
        )
        .unwrap_err();
        assert_eq!(e, ShotError::InvalidBins(MAX_BINS + 1));
        assert!(shot(
            &mesh,
            &ShotParams {
                radius: 0.3,
                n_bins: 1
            }
        )
        .is_ok());
        let mut broken = mesh.clone();
        broken.vertices[3].y = f64::NAN;
        let e = shot(
            &broken,
            &ShotParams {
                radius: 0.3,
                n_bins: 10,
            },
        )
        .unwrap_err();
        assert_eq!(e, ShotError::NonFiniteVertex(3));
    }

    #[test]
    fn descriptors_have_unit_norm() {
        let (v, f) = bumpy_ellipsoid(3, 2);
        let mesh = mesh_of(&v, &f);
        let r = shot(
            &mesh,
            &ShotParams {
                radius: 0.3,
                n_bins: 16,
            },
        )
        .unwrap();
        assert!(r.sparse_support.is_empty());
        for i in 0..mesh.n_vertices() {
            let row = r.row(i);
            assert!(row.iter().all(|x| x.is_finite() && *x >= 0.0));
            let norm = row.iter().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt();
            assert!((norm - 1.0).abs() < 1e-5, "vertex {i}: norm {norm}");
        }
    }

    #[test]
    fn invariant_to_rigid_motion() {
        let (v, f) = bumpy_ellipsoid(4, 3);
        let mesh = mesh_of(&v, &f);
        let params = ShotParams {
            radius: 0.25,
            n_bins: 10,
        };
        let base = shot(&mesh, &params).unwrap();
        assert!(base.sparse_support.is_empty());
        let mut rng = Rng(17);
        for _ in 0..3 {
            let q = rng.rotation();
            let shift = DVec3::new(rng.signed(), rng.signed(), rng.signed()) * 10.0;
            let moved: Vec<[f64; 3]> = v
                .iter()
                .map(|p| (q * DVec3::from_array(*p) + shift).to_array())
                .collect();
            let other = shot(&mesh_of(&moved, &f), &params).unwrap();
            let d = max_abs_diff(&base.descriptors, &other.descriptors);
            assert!(d < 1e-4, "max descriptor difference after a rigid motion: {d}");
        }
    }

    #[test]
    fn invariant_to_vertex_order() {
        let (v, f) = bumpy_ellipsoid(3, 4);
        let n = v.len();
        // new_index[i]: where original vertex i goes (Fisher–Yates shuffle).
        let mut new_index: Vec<usize> = (0..n).collect();
        let mut rng = Rng(99);
        for k in (1..n).rev() {
            let j = (rng.next_u64() % (k as u64 + 1)) as usize;
            new_index.swap(k, j);
        }
        let mut pv = vec![[0.0; 3]; n];
        for (i, p) in v.iter().enumerate() {
            pv[new_index[i]] = *p;
        }
        let pf: Vec<[i64; 3]> = f
            .iter()
            .map(|t| t.map(|i| new_index[i as usize] as i64))
            .collect();
        let params = ShotParams {
            radius: 0.3,
            n_bins: 16,
        };
        let a = shot(&mesh_of(&v, &f), &params).unwrap();
        let b = shot(&mesh_of(&pv, &pf), &params).unwrap();
        for (i, &k) in new_index.iter().enumerate() {
            let d = max_abs_diff(a.row(i), b.row(k));
            assert!(d < 1e-5, "vertex {i}: difference {d}");
        }
    }

    #[test]
    fn sparse_support_is_listed_and_zero() {
        let (v, f) = bumpy_ellipsoid(2, 5);
        let mesh = mesh_of(&v, &f);
        // Far below the edge length: every support is the vertex alone.
        let r = shot(
            &mesh,
            &ShotParams {
                radius: 1e-3,
                n_bins: 10,
            },
        )
        .unwrap();
        assert_eq!(
            r.sparse_support,
            (0..mesh.n_vertices() as u32).collect::<Vec<_>>()
        );
        assert!(r.descriptors.iter().all(|&x| x == 0.0));
        // Large enough for everything.
        let r = shot(
            &mesh,
            &ShotParams {
                radius: 0.5,
                n_bins: 10,
            },
        )
        .unwrap();
        assert!(r.sparse_support.is_empty());
    }

    #[test]
    fn frame_is_orthonormal_and_follows_normals() {
        let (v, f) = bumpy_ellipsoid(3, 6);
        let mesh = mesh_of(&v, &f);
        let normals = mesh.vertex_normals();
        let support = Support {
            points: &mesh.vertices,
            normals: &normals,
            radius: 0.3,
            n_bins: 10,
        };
        let r2 = 0.09;
        let mut hist = vec![0.0; shot_dim(10)];
        for (i, &p) in mesh.vertices.iter().enumerate() {
            let mut nbrs = Vec::new();
            for (j, q) in mesh.vertices.iter().enumerate() {
                if (*q - p).length_squared() <= r2 {
                    support.push(i, j, &mut nbrs);
                }
            }
            let fr = support.frame(i, &nbrs).unwrap();
            for (a, b) in [(fr.x, fr.y), (fr.y, fr.z), (fr.z, fr.x)] {
                assert!(a.dot(b).abs() < 1e-12);
                assert!((a.length() - 1.0).abs() < 1e-12);
            }
            assert!((fr.x.cross(fr.y) - fr.z).length() < 1e-12, "right-handed");
            assert!(fr.z.dot(normals[i]) > 0.5, "z follows the outward normal at {i}");
            // Each support point other than the centre adds mass 1.
            support.accumulate(&nbrs, &fr, &mut hist);
            let mass: f64 = hist.iter().sum();
            assert!((mass - nbrs.len() as f64).abs() < 1e-9);
            assert!(hist.iter().all(|&h| h >= 0.0));
        }
    }

    #[test]
    fn flat_patch_fills_only_the_top_cosine_bin() {
        // A jittered planar grid: every normal is +z, so cos θ = 1 everywhere.
        let k = 12;
        let mut rng = Rng(7);
        let mut v = Vec::new();
        for r in 0..k {
            for c in 0..k {
                v.push([c as f64 + 0.2 * rng.signed(), r as f64 + 0.2 * rng.signed(), 0.0]);
            }
        }
        let mut f = Vec::new();
        for r in 0..k - 1 {
            for c in 0..k - 1 {
                let i = (r * k + c) as i64;
                let k = k as i64;
                f.push([i, i + 1, i + k + 1]);
                f.push([i, i + k + 1, i + k]);
            }
        }
        let mesh = mesh_of(&v, &f);
        let n_bins = 10;
        let r = shot(&mesh, &ShotParams { radius: 3.0, n_bins }).unwrap();
        assert!(r.sparse_support.is_empty());
        for i in 0..mesh.n_vertices() {
            for (b, &x) in r.row(i).iter().enumerate() {
                if b % (n_bins + 1) != n_bins {
                    assert_eq!(x, 0.0, "vertex {i} bin {b}");
                }
            }
        }
    }

    #[test]
    fn fast_atan2_matches_std() {
        let mut rng = Rng(5);
        let mut pts: Vec<(f64, f64)> = (0..100_000).map(|_| (rng.signed(), rng.signed())).collect();
        for a in [0.0, -0.0, 1.0, -1.0, 1e-300, 3.0] {
            for b in [0.0, -0.0, 1.0, -1.0, 1e-300, 3.0] {
                pts.push((a, b));
            }
        }
        for (y, x) in pts {
            let want = if x == 0.0 && y == 0.0 {
                0.0
            } else {
                y.atan2(x) / std::f64::consts::FRAC_PI_2
            };
            let got = atan2_quarter_turns(y, x);
            // ±2 are the same direction (the negative x axis).
            let err = (got - want)
                .abs()
                .min((got.abs() - 2.0).abs() + (want.abs() - 2.0).abs());
            assert!(err < 1e-11, "atan2({y}, {x}): {got} vs {want}");
        }
    }

    #[test]
    fn eigen_solver_diagonalises() {
        let mut rng = Rng(11);
        let mut cases: Vec<[[f64; 3]; 3]> = vec![
            [[0.0; 3]; 3],
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            [[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            [[1e-12, 0.0, 0.0], [0.0, 3e-12, 1e-13], [0.0, 1e-13, 2e-12]],
        ];
        for _ in 0..200 {
            let q = rng.rotation();
            // Repeated eigenvalues now and then.
            let l = [rng.signed(), rng.signed(), rng.signed()];
            let l = if rng.uniform() < 0.3 {
                [l[0], l[0], l[2]]
            } else {
                l
            };
            let basis = [q * DVec3::X, q * DVec3::Y, q * DVec3::Z];
            let mut m = [[0.0; 3]; 3];
            for (r, row) in m.iter_mut().enumerate() {
                for (c, x) in row.iter_mut().enumerate() {
                    *x = (0..3).map(|k| l[k] * basis[k][r] * basis[k][c]).sum();
                }
            }
            cases.push(m);
        }
        for m in cases {
            let (vals, vecs) = sym_eigen3(m);
            let scale = m
                .iter()
                .flatten()
                .map(|c| c.abs())
                .fold(0.0, f64::max)
                .max(f64::MIN_POSITIVE);
            assert!(vals[0] <= vals[1] && vals[1] <= vals[2]);
            for (k, e) in vecs.iter().enumerate() {
                let me = DVec3::new(
                    m[0][0] * e.x + m[0][1] * e.y + m[0][2] * e.z,
                    m[1][0] * e.x + m[1][1] * e.y + m[1][2] * e.z,
                    m[2][0] * e.x + m[2][1] * e.y + m[2][2] * e.z,
                );
                assert!((me - *e * vals[k]).length() <= 1e-12 * scale, "{m:?}");
                for f in &vecs[k + 1..] {
                    assert!(e.dot(*f).abs() < 1e-12);
                }
                assert!((e.length() - 1.0).abs() < 1e-12);
            }
        }
    }

    /// Vertices and faces of a binary little-endian PLY with float/double x, y, z vertex
    /// properties (others skipped) and a `list uchar int|uint` face property.
    fn read_ply(path: &std::path::Path) -> std::io::Result<RawMesh> {
        let bytes = std::fs::read(path)?;
        let end = b"end_header\n";
        let body = bytes
            .windows(end.len())
            .position(|w| w == end)
            .expect("PLY header")
            + end.len();
        let header = std::str::from_utf8(&bytes[..body]).expect("ASCII header");
        assert!(
            header.contains("format binary_little_endian"),
            "only binary little-endian PLY"
        );
        let (mut nv, mut nf, mut in_vertex) = (0usize, 0usize, false);
        let mut vprops: Vec<(String, usize)> = Vec::new();
        for line in header.lines() {
            let w: Vec<&str> = line.split_whitespace().collect();
            match w.as_slice() {
                ["element", "vertex", n] => (nv, in_vertex) = (n.parse().unwrap(), true),
                ["element", "face", n] => (nf, in_vertex) = (n.parse().unwrap(), false),
                ["property", "list", count, index, _] if !in_vertex => {
                    assert!(
                        matches!(*count, "uchar" | "uint8"),
                        "face list count type {count}"
                    );
                    assert!(
                        matches!(*index, "int" | "uint" | "int32" | "uint32"),
                        "index type {index}"
                    );
                }
                ["property", ty, name] if in_vertex => {
                    let size = match *ty {
                        "char" | "uchar" | "int8" | "uint8" => 1,
                        "short" | "ushort" | "int16" | "uint16" => 2,
                        "int" | "uint" | "float" | "int32" | "uint32" | "float32" => 4,
                        "double" | "float64" => 8,
                        _ => panic!("vertex property type {ty}"),
                    };
                    vprops.push((name.to_string(), size));
                }
                _ => {}
            }
        }
        let stride: usize = vprops.iter().map(|p| p.1).sum();
        let offset = |name: &str| {
            let k = vprops
                .iter()
                .position(|p| p.0 == name)
                .expect("x, y, z properties");
            (vprops[..k].iter().map(|p| p.1).sum::<usize>(), vprops[k].1)
        };
        let xyz = [offset("x"), offset("y"), offset("z")];
        let read = |at: usize, size: usize| match size {
            4 => f32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as f64,
            8 => f64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()),
            _ => panic!("coordinates must be float or double"),
        };
        let verts = (0..nv)
            .map(|i| xyz.map(|(o, s)| read(body + i * stride + o, s)))
            .collect();
        let mut at = body + nv * stride;
        let mut faces = Vec::with_capacity(nf);
        for _ in 0..nf {
            assert_eq!(bytes[at], 3, "triangles only");
            let idx = |k: usize| {
                let s = at + 1 + 4 * k;
                i32::from_le_bytes(bytes[s..s + 4].try_into().unwrap()) as i64
            };
            faces.push([idx(0), idx(1), idx(2)]);
            at += 13;
        }
        Ok((verts, faces))
    }

    /// Sanity on FAUST: a rigid motion changes few descriptors, and nearest descriptors
    /// between two registered scans (same vertex order) often land near the true vertex.
    /// `cargo test --release --lib shot::tests::faust_sanity -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn faust_sanity() {
        let dir = std::path::Path::new("/work/shared/data/MPI-FAUST/training/registrations");
        let (Ok((v0, f0)), Ok((v1, f1))) = (
            read_ply(&dir.join("tr_reg_000.ply")),
            read_ply(&dir.join("tr_reg_001.ply")),
        ) else {
            eprintln!("FAUST not found; skipped");
            return;
        };
        let accept = Accept {
            boundary: true,
            multiple_components: true,
        };
        let m0 = Mesh::new(&v0, &f0, accept).unwrap();
        let m1 = Mesh::new(&v1, &f1, accept).unwrap();
        let mut rng = Rng(3);
        let q = rng.rotation();
        let moved: Vec<[f64; 3]> = v0
            .iter()
            .map(|p| (q * DVec3::from_array(*p) + DVec3::splat(5.0)).to_array())
            .collect();
        let mm = Mesh::new(&moved, &f0, accept).unwrap();
        for radius in [0.05, 0.1, 0.15] {
            let params = ShotParams { radius, n_bins: 16 };
            let (a, b, c) = (
                shot(&m0, &params).unwrap(),
                shot(&m1, &params).unwrap(),
                shot(&mm, &params).unwrap(),
            );
            let n = m0.n_vertices();
            let changed = (0..n)
                .filter(|&i| max_abs_diff(a.row(i), c.row(i)) > 1e-4)
                .count();
            // Nearest descriptor in scan 1 for every 10th vertex of scan 0.
            let queries: Vec<usize> = (0..n).step_by(10).collect();
            let errors: Vec<f64> = queries
                .par_iter()
                .map(|&i| {
                    let qa = a.row(i);
                    let best = (0..n)
                        .map(|j| {
                            (
                                j,
                                qa.iter()
                                    .zip(b.row(j))
                                    .map(|(x, y)| (x - y) * (x - y))
                                    .sum::<f32>(),
                            )
                        })
                        .min_by(|x, y| x.1.total_cmp(&y.1))
                        .unwrap()
                        .0;
                    (m1.vertices[best] - m1.vertices[i]).length()
                })
                .collect();
            let within = |r: f64| errors.iter().filter(|&&e| e <= r).count() as f64 / errors.len() as f64;
            let same: f64 = (0..n)
                .map(|i| {
                    a.row(i)
                        .iter()
                        .zip(b.row(i))
                        .map(|(x, y)| (x * y) as f64)
                        .sum::<f64>()
                })
                .sum::<f64>()
                / n as f64;
            println!(
                "R={radius}: {changed}/{n} vertices change by > 1e-4 under a rigid motion; \
                 mean cosine of corresponding descriptors {same:.3}; nearest descriptor within \
                 5 cm of the true vertex {:.1}%, within 10 cm {:.1}%",
                100.0 * within(0.05),
                100.0 * within(0.10)
            );
        }
    }

    /// Timing on FAUST: `cargo test --release --lib shot::tests::faust_timing -- --ignored
    /// --nocapture`.
    #[test]
    #[ignore]
    fn faust_timing() {
        let path = std::path::Path::new("/work/shared/data/MPI-FAUST/training/registrations/tr_reg_000.ply");
        let Ok((v, f)) = read_ply(path) else {
            eprintln!("{} not found; skipped", path.display());
            return;
        };
        let mesh = Mesh::new(
            &v,
            &f,
            Accept {
                boundary: true,
                multiple_components: true,
            },
        )
        .unwrap();
        println!(
            "{} vertices, {} faces, {} rayon threads",
            mesh.n_vertices(),
            mesh.faces.len(),
            rayon::current_num_threads()
        );
        let coords: Vec<[f64; 3]> = mesh.vertices.iter().map(|v| v.to_array()).collect();
        let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&coords).unwrap();
        for radius in [0.05, 0.1, 0.15, 0.221] {
            let t = std::time::Instant::now();
            let total: usize = coords
                .par_iter()
                .map(|c| {
                    let mut k = 0;
                    tree.query(c)
                        .within::<SquaredEuclidean<f64>>(radius * radius)
                        .unsorted()
                        .visit(|_| k += 1);
                    k
                })
                .sum();
            println!(
                "R={radius}: {:.1} support vertices on average; queries alone {:.1} ms",
                total as f64 / coords.len() as f64,
                t.elapsed().as_secs_f64() * 1e3
            );
        }
        for n_bins in [16, 10] {
            for radius in [0.05, 0.1, 0.15, 0.221] {
                let params = ShotParams { radius, n_bins };
                let mut times = Vec::new();
                let mut result = None;
                for _ in 0..7 {
                    let t = std::time::Instant::now();
                    result = Some(shot(&mesh, &params).unwrap());
                    times.push(t.elapsed().as_secs_f64());
                }
                times.sort_by(f64::total_cmp);
                let r = result.unwrap();
                println!(
                    "SHOT-{} R={radius}: min {:.1} ms, median {:.1} ms, {} sparse",
                    r.dim,
                    times[0] * 1e3,
                    times[3] * 1e3,
                    r.sparse_support.len()
                );
            }
        }
    }
}
