//! Patch operators of a geodesic CNN (Masci et al., "Geodesic convolutional neural networks on
//! Riemannian manifolds", 2015): a sparse matrix D of shape (V·Nρ·Nθ, V) with
//! row i·Nρ·Nθ + r·Nθ + t (θ fastest) holding the weights that interpolate a per-vertex
//! signal at bin (r, t) of the geodesic polar disk around vertex i.
//!
//! Two interpolations:
//! - `Soft`, the original GCNN's: vertex j of the disk of i contributes to bin (r, t) with
//!   exp(−(ρ_ij − ρ_r)²/σ_ρ²) · exp(−(θ_ij ⊖ θ_t)²/σ_θ²) · a_j (a_j its area), weights below
//!   `prune` times the row's largest are dropped, and each row is normalised to sum 1. The
//!   centre (ρ = 0, no angle) contributes to every angular bin alike.
//! - `Barycentric`: the disk, marched two mean edge lengths beyond ρ₀ so that its rim is
//!   covered, is laid out in the plane at (ρ cos θ, ρ sin θ), Delaunay triangulated (spade),
//!   and each bin centre takes the three barycentric weights of the triangle that contains
//!   it; a centre outside the triangulated disk (a disk cut by a boundary) takes its nearest
//!   disk vertex and is counted.
//! - `Toolbox`: the memberships of Masci et al.'s data-preparation toolbox (the MATLAB code
//!   that made GCNN's inputs; `compute_extraction.m`, `compute_disk.m`,
//!   `get_descriptor_from_net.m`), described in `docs/geometry.md`: the disk is marched to
//!   `reach`·ρ₀, each vertex shares one unit of membership among the rings (a sigmoid for the
//!   first, narrow Gaussians for the others, both `fhs` wide) and one among the rays
//!   (exp(−(d_t/ρ)²/`fha`), d_t its distance to ray t), the centre takes no part, and each
//!   bin keeps the weights above 1 % of its largest, normalised; a bin nothing reaches is an
//!   empty row.
//!
//! Ring centres are ρ_r = (r + ½)·ρ₀/Nρ and ray directions θ_t = 2π·t/Nθ.

use crate::fast_marching::{all_disks, march, sort_disk, Disks, Graph, Scratch};
use crate::mesh::Mesh;
use rayon::prelude::*;
use std::f64::consts::TAU;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// How a bin centre takes its value from the disk's vertices.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Interpolation {
    /// Gaussian ring × ray memberships times vertex area (original GCNN). `sigma_rho` and
    /// `sigma_theta` are in units of the ring spacing ρ₀/Nρ and the ray spacing 2π/Nθ.
    Soft {
        sigma_rho: f64,
        sigma_theta: f64,
        prune: f64,
    },
    /// Three barycentric weights in the Delaunay triangulation of the polar chart.
    Barycentric,
    /// The GCNN toolbox's per-vertex ring and ray memberships over a disk marched to
    /// `reach`·ρ₀; `fhs` is the ring softness (in units of the ring spacing, and of the first
    /// ring's centre for its sigmoid), `fha` the ray softness.
    Toolbox { fhs: f64, fha: f64, reach: f64 },
}

impl Interpolation {
    /// The defaults of the original: one ring and one ray spacing, pruning below 1 %.
    pub const SOFT: Interpolation = Interpolation::Soft {
        sigma_rho: 1.0,
        sigma_theta: 1.0,
        prune: 0.01,
    };
    /// The toolbox's own settings (`run_forrest_run.m`: fhs 0.2, fha 0.01; distances
    /// marched to 1.5 ρ₀ in `compute_extraction.m`).
    pub const TOOLBOX: Interpolation = Interpolation::Toolbox {
        fhs: 0.2,
        fha: 0.01,
        reach: 1.5,
    };
}

/// Toolbox: ring memberships at or below this (after sharing) are dropped, as there.
const TOOLBOX_RING_KEEP: f64 = 1e-3;
/// Toolbox: a bin keeps the weights above this fraction of its largest, as there.
const TOOLBOX_PRUNE: f64 = 0.01;
/// Toolbox: its radius on shapes scaled to unit geodesic diameter (the frame of its products).
const TOOLBOX_FRAME_RADIUS: f64 = 0.01;
/// Toolbox: distances are floored at this fraction of ρ₀ before ρ divides them (the
/// toolbox floors at 1e-5 of the diameter, which is this at its radius of 1 %).
const TOOLBOX_FLOOR: f64 = 1e-3;

/// Parameters of a patch operator.
#[derive(Clone, Copy, Debug)]
pub struct PatchParams {
    pub n_rho: usize,
    pub n_theta: usize,
    /// Disk radius ρ₀, absolute (mesh units).
    pub radius: f64,
    pub interpolation: Interpolation,
    /// Budget of non-zeros: the build stops with [`PatchError::OverBudget`] as soon as the
    /// rows made so far hold more, before the operator is assembled. `None`: no budget
    /// (only the 32-bit index limit).
    pub max_entries: Option<usize>,
}

/// Most bins per disk (n_rho · n_theta); the thesis uses 80.
pub const MAX_BINS: usize = 1 << 16;

/// Errors of bad parameters.
#[derive(Debug, thiserror::Error)]
pub enum PatchError {
    #[error("radius must be positive and finite, got {0}")]
    Radius(f64),
    #[error("n_rho and n_theta must be at least 1 and n_rho·n_theta at most 65536, got {0} and {1}")]
    Bins(usize, usize),
    #[error("softness parameters must be positive, prune in [0, 1) and reach finite and at least 1: {0:?}")]
    Soft(Interpolation),
    #[error("the operator would have {0} rows or non-zeros, more than a 32-bit index can address")]
    TooLarge(usize),
    /// The rows of `vertices_done` of the `vertices` centres (an even sample of the mesh)
    /// held `entries_so_far` non-zeros; at that rate the whole operator would hold
    /// `projected_entries`, more than `budget` (refused by a probe before the disks are
    /// marched when more than twice it, else as soon as the rows made pass it).
    #[error(
        "the patch operator would have about {projected_entries} non-zeros, more than the budget of \
         {budget} ({entries_so_far} in the rows of {vertices_done} of {vertices} centres)"
    )]
    OverBudget {
        entries_so_far: usize,
        vertices_done: usize,
        vertices: usize,
        projected_entries: usize,
        budget: usize,
    },
}

/// A CSR patch operator and what was unusual about its disks.
#[derive(Clone, Debug, Default)]
pub struct PatchOperator {
    pub n_rows: usize,
    pub n_cols: usize,
    /// (n_rows + 1,) row offsets.
    pub indptr: Vec<i32>,
    /// (nnz,) column (vertex) indices, sorted within each row.
    pub indices: Vec<i32>,
    /// (nnz,) weights; each non-empty row sums to 1.
    pub data: Vec<f32>,
    /// Centres whose disk reached a boundary.
    pub truncated: Vec<u32>,
    /// Centres whose disk holds no vertex but the centre.
    pub empty: Vec<u32>,
    /// Bins (rows) whose centre fell outside the triangulated disk (barycentric only).
    pub outside_bins: usize,
    /// Disk vertices left out of a polar chart: coincident with an earlier one, or not
    /// representable by spade (barycentric only).
    pub skipped_chart_points: usize,
}

/// Build the patch operator of `mesh` (with its fast-marching `graph`).
pub fn patch_operator(mesh: &Mesh, graph: &Graph, params: &PatchParams) -> Result<PatchOperator, PatchError> {
    check(params)?;
    // Barycentric bins near the rim need the triangles that straddle it: march two mean
    // edge lengths further, so only disks cut by a boundary leave bins uncovered.
    let reach = match params.interpolation {
        Interpolation::Soft { .. } => params.radius,
        Interpolation::Barycentric => params.radius + 2.0 * mesh.mean_edge_length(),
        Interpolation::Toolbox { reach, .. } => reach * params.radius,
    };
    if let Some(budget) = params.max_entries {
        probe(mesh, graph, params, reach, budget)?;
    }
    let mut disks = all_disks(graph, mesh.n_vertices(), reach, true);
    if reach > params.radius {
        // Empty and truncated mean the same as for soft disks: judged within the radius,
        // from the members of the wider disk that lie within it (a second march to the
        // radius took a sixth of the toolbox operator's time on FAUST).
        (disks.truncated, disks.empty) = within_radius(graph, &disks, params.radius);
    }
    from_disks(mesh, &disks, params)
}

/// (truncated, empty) centres of `disks` judged within `radius`: a disk member at most
/// `radius` away lies on a boundary, or no member but the centre is that close.
fn within_radius(graph: &Graph, disks: &Disks, radius: f64) -> (Vec<u32>, Vec<u32>) {
    let (mut truncated, mut empty) = (Vec::new(), Vec::new());
    for i in 0..disks.offsets.len() - 1 {
        let range = disks.offsets[i]..disks.offsets[i + 1];
        let mut inside = 0usize;
        let mut cut = false;
        for (&v, &d) in disks.vertices[range.clone()].iter().zip(&disks.dist[range]) {
            if d <= radius {
                inside += 1;
                cut |= graph.on_boundary[v as usize];
            }
        }
        if cut {
            truncated.push(i as u32);
        }
        if inside <= 1 {
            empty.push(i as u32);
        }
    }
    (truncated, empty)
}

fn check(p: &PatchParams) -> Result<(), PatchError> {
    if !(p.radius.is_finite() && p.radius > 0.0) {
        return Err(PatchError::Radius(p.radius));
    }
    if p.n_rho == 0 || p.n_theta == 0 || p.n_rho.checked_mul(p.n_theta).is_none_or(|b| b > MAX_BINS) {
        return Err(PatchError::Bins(p.n_rho, p.n_theta));
    }
    if let Interpolation::Soft {
        sigma_rho,
        sigma_theta,
        prune,
    } = p.interpolation
    {
        if !(sigma_rho > 0.0 && sigma_theta > 0.0 && (0.0..1.0).contains(&prune)) {
            return Err(PatchError::Soft(p.interpolation));
        }
    }
    if let Interpolation::Toolbox { fhs, fha, reach } = p.interpolation {
        if !(fhs > 0.0 && fha > 0.0 && reach >= 1.0 && reach.is_finite()) {
            return Err(PatchError::Soft(p.interpolation));
        }
    }
    Ok(())
}

/// The rows of one centre: for each of its Nρ·Nθ bins, (vertex, weight) pairs sorted by vertex.
struct Rows {
    counts: Vec<u32>,
    entries: Vec<(u32, f32)>,
    outside: usize,
    skipped_points: usize,
}

/// Build the operator from precomputed disks with angles.
pub fn from_disks(mesh: &Mesh, disks: &Disks, params: &PatchParams) -> Result<PatchOperator, PatchError> {
    check(params)?;
    let n = mesh.n_vertices();
    let bins = params.n_rho * params.n_theta;
    if n.saturating_mul(bins) >= i32::MAX as usize {
        return Err(PatchError::TooLarge(n.saturating_mul(bins)));
    }
    let areas = mesh.vertex_areas();
    // Centres are visited in a strided order, so that the rows made before a stop are an
    // even sample of the mesh and entries_so_far · V / vertices_done projects the total.
    let stride = spread_stride(n);
    let limit = params.max_entries.unwrap_or(usize::MAX).min(i32::MAX as usize);
    let entries = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let visited: Result<Vec<Rows>, ()> = (0..n)
        .into_par_iter()
        .with_min_len(32)
        .map_init(Vec::new, |scratch: &mut Vec<f64>, k| {
            if stop.load(Ordering::Relaxed) {
                return Err(());
            }
            let i = (k * stride) % n;
            let range = disks.offsets[i]..disks.offsets[i + 1];
            let members = &disks.vertices[range.clone()];
            let rho = &disks.dist[range.clone()];
            let theta = &disks.angle[range];
            let rows = rows_of(i as u32, members, rho, theta, &areas, params, scratch);
            done.fetch_add(1, Ordering::Relaxed);
            if entries.fetch_add(rows.entries.len(), Ordering::Relaxed) + rows.entries.len() > limit {
                stop.store(true, Ordering::Relaxed);
                return Err(());
            }
            Ok(rows)
        })
        .collect();
    let Ok(visited) = visited else {
        let (entries_so_far, vertices_done) = (entries.into_inner(), done.into_inner());
        let projected_entries = (entries_so_far as f64 * n as f64 / vertices_done.max(1) as f64) as usize;
        return Err(match params.max_entries {
            Some(budget) if entries_so_far > budget => PatchError::OverBudget {
                entries_so_far,
                vertices_done,
                vertices: n,
                projected_entries,
                budget,
            },
            _ => PatchError::TooLarge(projected_entries.max(entries_so_far)),
        });
    };
    // Back to vertex order: centre i was visited at k with i = k·stride mod n.
    let mut slot = vec![0u32; n];
    for k in 0..n {
        slot[(k * stride) % n] = k as u32;
    }
    let mut visited: Vec<Option<Rows>> = visited.into_iter().map(Some).collect();
    let per_centre = slot
        .iter()
        .map(|&k| visited[k as usize].take().expect("each centre once"));
    let nnz = entries.into_inner();
    let mut op = PatchOperator {
        n_rows: n * bins,
        n_cols: n,
        indptr: Vec::with_capacity(n * bins + 1),
        indices: Vec::with_capacity(nnz),
        data: Vec::with_capacity(nnz),
        truncated: disks.truncated.clone(),
        empty: disks.empty.clone(),
        outside_bins: 0,
        skipped_chart_points: 0,
    };
    op.indptr.push(0);
    for rows in per_centre {
        let mut at = op.indices.len() as i32;
        for c in rows.counts {
            at += c as i32;
            op.indptr.push(at);
        }
        for (v, w) in rows.entries {
            op.indices.push(v as i32);
            op.data.push(w);
        }
        op.outside_bins += rows.outside;
        op.skipped_chart_points += rows.skipped_points;
    }
    Ok(op)
}

/// The rows of centre `centre` from its disk (members sorted by vertex).
fn rows_of(
    centre: u32,
    members: &[u32],
    rho: &[f64],
    theta: &[f64],
    areas: &[f64],
    params: &PatchParams,
    scratch: &mut Vec<f64>,
) -> Rows {
    match params.interpolation {
        Interpolation::Soft {
            sigma_rho,
            sigma_theta,
            prune,
        } => soft_rows(
            centre,
            members,
            rho,
            theta,
            areas,
            params,
            (sigma_rho, sigma_theta, prune),
            scratch,
        ),
        Interpolation::Barycentric => barycentric_rows(centre, members, rho, theta, params),
        Interpolation::Toolbox { fhs, fha, .. } => {
            toolbox_rows(centre, members, rho, theta, areas, params, (fhs, fha), scratch)
        }
    }
}

/// Centres a budgeted build samples before it marches every disk.
const PROBE_CENTRES: usize = 1000;

/// Before every disk is marched (minutes and gigabytes on a large mesh), the rows of
/// `PROBE_CENTRES` centres spread over the mesh project the operator's size; one projected
/// past twice the budget is refused at once. Meshes under 8 probes are left to the build's
/// own count.
fn probe(
    mesh: &Mesh,
    graph: &Graph,
    params: &PatchParams,
    reach: f64,
    budget: usize,
) -> Result<(), PatchError> {
    let n = mesh.n_vertices();
    if n < 8 * PROBE_CENTRES {
        return Ok(());
    }
    let stride = spread_stride(n);
    let areas = mesh.vertex_areas();
    let entries: usize = (0..PROBE_CENTRES)
        .into_par_iter()
        .with_min_len(PROBE_CENTRES / 16)
        .map_init(
            || (Scratch::new(n), Vec::new()),
            |(marching, scratch), k| {
                let i = ((k * stride) % n) as u32;
                let disk = sort_disk(march(graph, i, reach, true, marching));
                let rows = rows_of(
                    i,
                    &disk.vertices,
                    &disk.dist,
                    &disk.angle,
                    &areas,
                    params,
                    scratch,
                );
                rows.entries.len()
            },
        )
        .sum();
    let projected_entries = (entries as f64 * n as f64 / PROBE_CENTRES as f64) as usize;
    if projected_entries / 2 > budget {
        return Err(PatchError::OverBudget {
            entries_so_far: entries,
            vertices_done: PROBE_CENTRES,
            vertices: n,
            projected_entries,
            budget,
        });
    }
    Ok(())
}

/// A stride coprime to `n` near n/φ: k ↦ k·stride mod n visits every centre once, and any
/// run of consecutive k spreads over the whole vertex range.
fn spread_stride(n: usize) -> usize {
    fn gcd(a: usize, b: usize) -> usize {
        if b == 0 {
            a
        } else {
            gcd(b, a % b)
        }
    }
    if n <= 2 {
        return 1;
    }
    let mut s = ((n as f64 * 0.618_033_988_7) as usize).max(1);
    while gcd(s, n) != 1 {
        s += 1;
    }
    s
}

#[allow(clippy::too_many_arguments)]
fn soft_rows(
    centre: u32,
    members: &[u32],
    rho: &[f64],
    theta: &[f64],
    areas: &[f64],
    p: &PatchParams,
    (sigma_rho, sigma_theta, prune): (f64, f64, f64),
    weights: &mut Vec<f64>,
) -> Rows {
    let (nr, nt) = (p.n_rho, p.n_theta);
    let ring = p.radius / nr as f64;
    let (sr, st) = (sigma_rho * ring, sigma_theta * TAU / nt as f64);
    let m = members.len();
    let mut rows = Rows {
        counts: Vec::with_capacity(nr * nt),
        entries: Vec::new(),
        outside: 0,
        skipped_points: 0,
    };
    // Separable memberships: radial (nr × m) and angular (nt × m).
    weights.clear();
    weights.resize((nr + nt) * m, 0.0);
    let (radial, angular) = weights.split_at_mut(nr * m);
    for (j, (&v, &r)) in members.iter().zip(rho).enumerate() {
        for b in 0..nr {
            let dr = r - (b as f64 + 0.5) * ring;
            radial[b * m + j] = (-(dr * dr) / (sr * sr)).exp() * areas[v as usize];
        }
        for t in 0..nt {
            angular[t * m + j] = if v == centre {
                1.0
            } else {
                let dt = crate::polar::angle_difference(theta[j], TAU * t as f64 / nt as f64);
                (-(dt * dt) / (st * st)).exp()
            };
        }
    }
    let mut row: Vec<f64> = vec![0.0; m];
    for b in 0..nr {
        for t in 0..nt {
            let mut max: f64 = 0.0;
            for j in 0..m {
                row[j] = radial[b * m + j] * angular[t * m + j];
                max = max.max(row[j]);
            }
            if max <= f64::MIN_POSITIVE {
                // Every product underflowed (tiny sigmas): redo this row in the log domain.
                let log_w: Vec<f64> = (0..m)
                    .map(|j| {
                        log_membership(rho[j] - (b as f64 + 0.5) * ring, sr, areas[members[j] as usize])
                            + if members[j] == centre {
                                0.0
                            } else {
                                let dt = crate::polar::angle_difference(theta[j], TAU * t as f64 / nt as f64);
                                -(dt * dt) / (st * st)
                            }
                    })
                    .collect();
                let top = log_w.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                for j in 0..m {
                    row[j] = (log_w[j] - top).exp();
                }
                max = 1.0;
            }
            let cut = prune * max;
            let total: f64 = row.iter().filter(|&&w| w >= cut && w > 0.0).sum();
            let mut count = 0;
            if total > 0.0 {
                for j in 0..m {
                    if row[j] >= cut && row[j] > 0.0 {
                        rows.entries.push((members[j], (row[j] / total) as f32));
                        count += 1;
                    }
                }
            }
            rows.counts.push(count);
        }
    }
    rows
}

/// Shares one unit among `log_w.len()` memberships given by their logarithms (a softmax).
fn share(log_w: &mut [f64]) {
    let top = log_w.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut total = 0.0;
    for w in log_w.iter_mut() {
        *w = (*w - top).exp();
        total += *w;
    }
    for w in log_w.iter_mut() {
        *w /= total;
    }
}

/// The toolbox's rows of one centre. For disk vertex j at distance ρ and angle θ:
/// - rings: log-memberships −log(1 + exp((ρ − m₀)/(fhs·m₀))) for the first ring (a sigmoid
///   that holds the centre) and −((ρ − m_r)/(fhs·Δ))² for the others (m_r the ring centres,
///   Δ the ring spacing), shared to sum 1, those at or below 1e-3 dropped. The sigmoid's tail
///   falls off more slowly than the Gaussians', so vertices beyond about 1.2 ρ₀ go to the
///   first ring, as in the toolbox;
/// - rays: exp(−(d_t/ρ)²/fha) shared to sum 1, where d_t is the distance in the polar chart
///   from j to ray t, the segment from the centre to ρ₀ along θ_t (the toolbox measures it by
///   fast marching from the vertices its traced ray touches);
/// - weight in bin (r, t): area · ring · ray. The centre takes none: the toolbox's rays
///   never touch their own centre, so its angular memberships vanish.
///
/// Each bin then keeps the weights above 1 % of its largest and is normalised to sum 1.
/// The products are formed as the toolbox forms them, in f32 with areas in its frame (below).
#[allow(clippy::too_many_arguments)]
fn toolbox_rows(
    centre: u32,
    members: &[u32],
    rho: &[f64],
    theta: &[f64],
    areas: &[f64],
    p: &PatchParams,
    (fhs, fha): (f64, f64),
    weights: &mut Vec<f64>,
) -> Rows {
    let (nr, nt) = (p.n_rho, p.n_theta);
    let spacing = p.radius / nr as f64;
    let first = 0.5 * spacing;
    let m = members.len();
    let rays: Vec<(f64, f64)> = (0..nt).map(|t| (TAU * t as f64 / nt as f64).sin_cos()).collect();
    // Memberships per vertex: nr ring shares then nt ray shares, vertex-major.
    weights.clear();
    weights.resize((nr + nt) * m, 0.0);
    for j in 0..m {
        let w = &mut weights[(nr + nt) * j..(nr + nt) * (j + 1)];
        if members[j] == centre {
            continue; // all zero
        }
        let r = rho[j].max(TOOLBOX_FLOOR * p.radius);
        let (ring, ray) = w.split_at_mut(nr);
        let x = (r - first) / (fhs * first);
        ring[0] = -(x.max(0.0) + (-x.abs()).exp().ln_1p()); // −log(1 + eˣ), stable
        for (b, lw) in ring.iter_mut().enumerate().skip(1) {
            let z = (r - (b as f64 + 0.5) * spacing) / (fhs * spacing);
            *lw = -z * z;
        }
        share(ring);
        for lw in ring.iter_mut() {
            if *lw <= TOOLBOX_RING_KEEP {
                *lw = 0.0;
            }
        }
        let (sin_j, cos_j) = theta[j].sin_cos();
        for (t, lw) in ray.iter_mut().enumerate() {
            // cos and |sin| of the angle from ray t to the vertex, by the difference formula
            // (one sin_cos a vertex instead of one a ray)
            let (sin_t, cos_t) = rays[t];
            let (along, across) = (
                r * (cos_j * cos_t + sin_j * sin_t),
                r * (sin_j * cos_t - cos_j * sin_t).abs(),
            );
            let d = if along <= 0.0 {
                r
            } else if along <= p.radius {
                across
            } else {
                across.hypot(along - p.radius)
            };
            *lw = -(d / r).powi(2) / fha;
        }
        share(ray);
    }
    let mut rows = Rows {
        counts: Vec::with_capacity(nr * nt),
        entries: Vec::new(),
        outside: 0,
        skipped_points: 0,
    };
    // The toolbox multiplies in single precision on shapes scaled to unit diameter, where its
    // radius is 0.01: a ray share that small underflows there and leaves its bin empty
    // instead of filling it from a vertex half a turn away. Its frame is reproduced: areas in
    // units of (100 ρ₀)², products in f32.
    let frame = (TOOLBOX_FRAME_RADIUS / p.radius).powi(2);
    let area: Vec<f32> = members
        .iter()
        .map(|&v| (areas[v as usize] * frame) as f32)
        .collect();
    // A vertex takes part in a ring or two: each ring's bins visit only the vertices with a
    // share of it (in disk order, so the sums and entries are those of a pass over all).
    let mut ring_members: Vec<usize> = Vec::with_capacity(m);
    let mut row: Vec<f32> = Vec::with_capacity(m);
    for b in 0..nr {
        ring_members.clear();
        ring_members.extend((0..m).filter(|&j| weights[(nr + nt) * j + b] > 0.0));
        for t in 0..nt {
            let mut max: f32 = 0.0;
            row.clear();
            for &j in &ring_members {
                let w = &weights[(nr + nt) * j..(nr + nt) * (j + 1)];
                let x = area[j] * w[b] as f32 * w[nr + t] as f32;
                row.push(x);
                max = max.max(x);
            }
            let cut = TOOLBOX_PRUNE as f32 * max;
            let kept = |w: f32| w > 0.0 && w > cut;
            let total: f64 = row.iter().copied().filter(|&w| kept(w)).map(f64::from).sum();
            let before = rows.entries.len();
            if total > 0.0 {
                for (&j, &x) in ring_members.iter().zip(&row) {
                    if kept(x) {
                        rows.entries.push((members[j], (f64::from(x) / total) as f32));
                    }
                }
            }
            rows.counts.push((rows.entries.len() - before) as u32);
        }
    }
    rows
}

/// log(exp(−dr²/σ²) · area).
fn log_membership(dr: f64, sigma: f64, area: f64) -> f64 {
    -(dr * dr) / (sigma * sigma) + area.ln()
}

/// A disk vertex placed in its polar chart, remembering its place in the disk.
#[derive(Clone, Copy)]
struct ChartPoint {
    position: spade::Point2<f64>,
    member: usize,
}

impl spade::HasPosition for ChartPoint {
    type Scalar = f64;
    fn position(&self) -> spade::Point2<f64> {
        self.position
    }
}

fn barycentric_rows(_centre: u32, members: &[u32], rho: &[f64], theta: &[f64], p: &PatchParams) -> Rows {
    use spade::{DelaunayTriangulation, FloatTriangulation, Triangulation};
    let (nr, nt) = (p.n_rho, p.n_theta);
    let mut rows = Rows {
        counts: Vec::with_capacity(nr * nt),
        entries: Vec::new(),
        outside: 0,
        skipped_points: 0,
    };
    let mut tri: DelaunayTriangulation<ChartPoint> = DelaunayTriangulation::new();
    for (j, (&r, &t)) in rho.iter().zip(theta).enumerate() {
        let position = spade::Point2::new(r * t.cos(), r * t.sin());
        // Coincident chart points keep the first vertex (spade would overwrite it), and a
        // point spade cannot represent (|x| > 3e60 or 0 < |x| < 2e-43) is counted.
        if tri.locate_vertex(position).is_some() || tri.insert(ChartPoint { position, member: j }).is_err() {
            rows.skipped_points += 1;
        }
    }
    let interpolator = tri.barycentric();
    let mut weights = Vec::with_capacity(3);
    let mut bin: Vec<(u32, f32)> = Vec::with_capacity(3);
    for b in 0..nr {
        let r = (b as f64 + 0.5) * p.radius / nr as f64;
        for t in 0..nt {
            let a = TAU * t as f64 / nt as f64;
            let q = spade::Point2::new(r * a.cos(), r * a.sin());
            bin.clear();
            if tri.num_inner_faces() > 0 {
                interpolator.get_weights(q, &mut weights);
                // A sliver hull face (collinear chart points, e.g. spokes along a straight
                // boundary) gives non-finite weights: treat the bin as outside.
                if weights.iter().all(|&(_, w)| w.is_finite()) {
                    for &(h, w) in &weights {
                        if w > 0.0 {
                            bin.push((members[tri.vertex(h).data().member], w as f32));
                        }
                    }
                }
            }
            if bin.is_empty() {
                rows.outside += 1;
                if let Some(h) = tri.nearest_neighbor(q) {
                    bin.push((members[h.data().member], 1.0));
                }
            }
            bin.sort_unstable_by_key(|e| e.0);
            let sum: f32 = bin.iter().map(|e| e.1).sum();
            for e in bin.iter_mut() {
                e.1 /= sum;
            }
            rows.counts.push(bin.len() as u32);
            rows.entries.extend_from_slice(&bin);
        }
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::tests::grid_mesh;
    use crate::mesh::Mesh;

    fn bumpy_plane(n: usize) -> Mesh {
        grid_mesh(n, n, |i, j| {
            let (x, y) = (i as f64, j as f64);
            [
                x + 0.2 * (y * 0.7).sin(),
                y,
                0.3 * (x * 0.4).sin() * (y * 0.3).cos(),
            ]
        })
    }

    fn row_sums(op: &PatchOperator) -> Vec<f64> {
        op.indptr
            .windows(2)
            .map(|w| {
                op.data[w[0] as usize..w[1] as usize]
                    .iter()
                    .map(|&x| x as f64)
                    .sum()
            })
            .collect()
    }

    #[test]
    fn every_row_sums_to_one_for_both_interpolations() {
        let mesh = bumpy_plane(20);
        let graph = Graph::new(&mesh);
        for interpolation in [Interpolation::SOFT, Interpolation::Barycentric] {
            let p = PatchParams {
                n_rho: 5,
                n_theta: 16,
                radius: 3.0,
                interpolation,
                max_entries: None,
            };
            let op = patch_operator(&mesh, &graph, &p).unwrap();
            assert_eq!(op.n_rows, 400 * 80);
            assert_eq!(op.indptr.len(), op.n_rows + 1);
            for s in row_sums(&op) {
                assert!((s - 1.0).abs() < 1e-5, "{interpolation:?}: row sum {s}");
            }
            for w in op.indptr.windows(2) {
                let cols = &op.indices[w[0] as usize..w[1] as usize];
                assert!(cols.windows(2).all(|c| c[0] < c[1]));
            }
            assert!(!op.truncated.is_empty(), "the plane has a boundary");
        }
    }

    #[test]
    fn toolbox_rows_sum_to_one_or_are_empty_and_leave_out_the_centre() {
        let mesh = bumpy_plane(20);
        let graph = Graph::new(&mesh);
        let p = PatchParams {
            n_rho: 5,
            n_theta: 16,
            radius: 3.0,
            interpolation: Interpolation::TOOLBOX,
            max_entries: None,
        };
        let op = patch_operator(&mesh, &graph, &p).unwrap();
        assert_eq!(op.n_rows, 400 * 80);
        let sums = row_sums(&op);
        assert!(sums.iter().all(|&s| s == 0.0 || (s - 1.0).abs() < 1e-5));
        assert!(sums.iter().filter(|&&s| s > 0.0).count() > op.n_rows / 2);
        for (row, w) in op.indptr.windows(2).enumerate() {
            let cols = &op.indices[w[0] as usize..w[1] as usize];
            assert!(cols.windows(2).all(|c| c[0] < c[1]));
            assert!(!cols.contains(&((row / 80) as i32)), "row {row} holds its centre");
        }
    }

    #[test]
    fn toolbox_sends_the_rim_beyond_the_first_ring_and_marks_rays_by_distance() {
        // One disk by hand: vertex 1 at 0.5 ρ₀ on ray 0, vertex 2 at 1.4 ρ₀ on ray 4 of 16,
        // vertex 3 at 0.95 ρ₀ half-way between rays 8 and 9 (areas 0.1-1 at ρ₀ = 1).
        let mesh = bumpy_plane(3);
        let disks = Disks {
            offsets: vec![0, 4, 4, 4, 4, 4, 4, 4, 4, 4],
            vertices: vec![0, 1, 2, 3],
            dist: vec![0.0, 0.5, 1.4, 0.95],
            angle: vec![0.0, 0.0, TAU * 4.0 / 16.0, TAU * 8.5 / 16.0],
            truncated: vec![],
            empty: vec![],
        };
        let p = PatchParams {
            n_rho: 5,
            n_theta: 16,
            radius: 1.0,
            interpolation: Interpolation::TOOLBOX,
            max_entries: None,
        };
        let op = from_disks(&mesh, &disks, &p).unwrap();
        let row = |r: usize, t: usize| {
            let w = &op.indptr[r * 16 + t..r * 16 + t + 2];
            let (a, b) = (w[0] as usize, w[1] as usize);
            op.indices[a..b]
                .iter()
                .copied()
                .zip(op.data[a..b].iter().copied())
                .collect::<Vec<_>>()
        };
        assert_eq!(row(2, 0), vec![(1, 1.0)]); // 0.5 ρ₀: the third ring
        assert_eq!(row(0, 4), vec![(2, 1.0)]); // 1.4 ρ₀: the first ring, not the last
        assert_eq!(row(4, 8).len(), 1);
        assert_eq!(row(4, 9).len(), 1); // between two rays: both
                                        // A bin more than a quarter turn from every vertex of its ring stays empty (the
                                        // toolbox's product underflows in f32), and so does a ring no vertex reaches.
        for t in [13, 14, 15, 0, 1, 2, 3, 4] {
            assert!(row(4, t).is_empty(), "ray {t}: {:?}", row(4, t));
        }
        assert!((0..16).all(|t| row(1, t).is_empty()));
    }

    #[test]
    fn a_budget_stops_the_build_early_and_projects_the_total() {
        let mesh = bumpy_plane(30);
        let graph = Graph::new(&mesh);
        for interpolation in [
            Interpolation::SOFT,
            Interpolation::Barycentric,
            Interpolation::TOOLBOX,
        ] {
            let mut p = PatchParams {
                n_rho: 5,
                n_theta: 16,
                radius: 4.0,
                interpolation,
                max_entries: None,
            };
            let full = patch_operator(&mesh, &graph, &p).unwrap();
            let nnz = full.data.len();
            p.max_entries = Some(nnz / 20);
            match patch_operator(&mesh, &graph, &p) {
                Err(PatchError::OverBudget {
                    entries_so_far,
                    vertices_done,
                    vertices,
                    projected_entries,
                    budget,
                }) => {
                    assert_eq!((vertices, budget), (900, nnz / 20));
                    assert!(entries_so_far > budget);
                    assert!(
                        vertices_done < vertices / 3,
                        "{interpolation:?}: {vertices_done} done"
                    );
                    let ratio = projected_entries as f64 / nnz as f64;
                    assert!(
                        (0.6..1.6).contains(&ratio),
                        "{interpolation:?}: projected {ratio} of nnz"
                    );
                }
                other => panic!("{interpolation:?}: expected OverBudget, got {other:?}"),
            }
            // A budget the operator fits: the same operator as without one.
            p.max_entries = Some(nnz);
            let op = patch_operator(&mesh, &graph, &p).unwrap();
            assert_eq!(
                (&op.indptr, &op.indices, &op.data),
                (&full.indptr, &full.indices, &full.data)
            );
        }
    }

    #[test]
    fn a_large_mesh_far_over_budget_is_refused_by_the_probe() {
        let mesh = bumpy_plane(100);
        let graph = Graph::new(&mesh);
        let mut p = PatchParams {
            n_rho: 5,
            n_theta: 16,
            radius: 3.0,
            interpolation: Interpolation::SOFT,
            max_entries: None,
        };
        let nnz = patch_operator(&mesh, &graph, &p).unwrap().data.len();
        p.max_entries = Some(nnz / 10);
        match patch_operator(&mesh, &graph, &p) {
            Err(PatchError::OverBudget {
                vertices_done,
                projected_entries,
                ..
            }) => {
                assert_eq!(vertices_done, PROBE_CENTRES);
                let ratio = projected_entries as f64 / nnz as f64;
                assert!((0.8..1.25).contains(&ratio), "projected {ratio} of nnz");
            }
            other => panic!("expected OverBudget, got {other:?}"),
        }
        // Within twice the budget the probe lets the build's own count decide.
        p.max_entries = Some(nnz * 2 / 3);
        assert!(matches!(
            patch_operator(&mesh, &graph, &p),
            Err(PatchError::OverBudget { vertices_done, .. }) if vertices_done > PROBE_CENTRES
        ));
        p.max_entries = Some(nnz);
        assert_eq!(patch_operator(&mesh, &graph, &p).unwrap().data.len(), nnz);
    }

    #[test]
    fn bad_parameters_are_rejected() {
        let mesh = bumpy_plane(5);
        let graph = Graph::new(&mesh);
        let mut p = PatchParams {
            n_rho: 5,
            n_theta: 16,
            radius: f64::NAN,
            interpolation: Interpolation::SOFT,
            max_entries: None,
        };
        assert!(matches!(
            patch_operator(&mesh, &graph, &p),
            Err(PatchError::Radius(_))
        ));
        p.radius = 1.0;
        p.n_theta = 0;
        assert!(matches!(
            patch_operator(&mesh, &graph, &p),
            Err(PatchError::Bins(..))
        ));
    }

    #[test]
    fn radius_below_the_shortest_edge_gives_empty_disks() {
        let mesh = bumpy_plane(6);
        let graph = Graph::new(&mesh);
        let p = PatchParams {
            n_rho: 2,
            n_theta: 4,
            radius: 0.1,
            interpolation: Interpolation::SOFT,
            max_entries: None,
        };
        let op = patch_operator(&mesh, &graph, &p).unwrap();
        assert_eq!(op.empty.len(), 36);
    }
}
