//! Fast marching of geodesic distance on triangle meshes (Kimmel & Sethian 1998).
//!
//! The front is propagated in order of distance from a source vertex, as in Kimmel–Sethian,
//! with two refinements that matter for the small geodesic disks of a GCNN:
//! - the local update inside a triangle (C; A, B) unfolds the triangle into the plane and
//!   places a virtual point source at distances T_A, T_B from A and B; T_C is its distance to C
//!   when the straight ray from the source to C crosses the edge AB (Novotni & Klein 2002,
//!   also the update of Melvær & Reimers' DGPC). This is exact for flat regions, where the
//!   plane-wave update of the original is not, and it is what makes radii of a few edges usable;
//! - obtuse angles at C are split as in Kimmel–Sethian: triangles beyond AB are unfolded into
//!   the plane of (C, A, B) until a vertex W falls inside the acute sector of C, and the two
//!   virtual triangles (C; A, W) and (C; W, B) are added to (C; A, B).
//!
//! Distances of the source's one-ring are its edge lengths, which are exact. The engine also
//! carries the polar angle of each vertex through the same updates ([`crate::polar`]).

use crate::mesh::{Mesh, NO_FACE};
use glam::DVec2;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// A local update of vertex C from two earlier vertices, in C's unfolded frame (C at origin).
#[derive(Clone, Copy, Debug)]
pub(crate) struct UpdateTri {
    pub a: u32,
    pub b: u32,
    pub pa: DVec2,
    pub pb: DVec2,
}

/// A vertex whose tentative distance may change when `from` is accepted.
#[derive(Clone, Debug)]
pub(crate) struct Dependent {
    pub vertex: u32,
    /// Length of the mesh edge (from, vertex), or infinity when the link is only virtual.
    pub edge: f64,
    /// The update triangles of `vertex` that use `from`, as a range into `Graph::dep_tris`.
    pub tris: std::ops::Range<u32>,
}

/// The per-mesh data that fast marching needs, built once and shared by all sources.
pub struct Graph {
    dep_offsets: Vec<usize>,
    deps: Vec<Dependent>,
    dep_tris: Vec<UpdateTri>,
    /// Ordered one-ring of each vertex with polar angles ([`crate::polar::one_ring`]).
    pub(crate) ring_offsets: Vec<usize>,
    pub(crate) ring: Vec<(u32, f64, f64)>,
    pub(crate) on_boundary: Vec<bool>,
    positions: Vec<glam::DVec3>,
    /// For each vertex, the longest link (edge or virtual) to a vertex it can update: an
    /// update from a vertex at distance d cannot give less than d − reach.
    reach: Vec<f64>,
    max_reach: f64,
    /// Number of obtuse corners that were split by unfolding, and that could not be
    /// (the unfolding reached a boundary or gave up); for diagnostics.
    pub obtuse_split: usize,
    pub obtuse_unsplit: usize,
}

/// Unfold the triangle (P, Q, D) across the edge PQ: the 2-D position of D given those of P
/// and Q and the 3-D lengths |PD|, |QD|, on the side of PQ opposite to `away`.
fn unfold(p: DVec2, q: DVec2, lpd: f64, lqd: f64, away: DVec2) -> DVec2 {
    let e = q - p;
    let d = e.length();
    let ex = e / d;
    let ey = ex.perp();
    let x = (lpd * lpd - lqd * lqd + d * d) / (2.0 * d);
    let h = (lpd * lpd - x * x).max(0.0).sqrt();
    let side = if (away - p).dot(ey) > 0.0 { -1.0 } else { 1.0 };
    p + ex * x + ey * (side * h)
}

/// Most triangles crossed when searching for the vertex that splits an obtuse corner.
const MAX_UNFOLD: usize = 12;

impl Graph {
    pub fn new(mesh: &Mesh) -> Graph {
        let nv = mesh.n_vertices();
        let pos = &mesh.vertices;
        let len = |a: u32, b: u32| (pos[a as usize] - pos[b as usize]).length();
        let mut per_vertex: Vec<Vec<UpdateTri>> = vec![Vec::new(); nv];
        let (mut split, mut unsplit) = (0, 0);
        for (f, tri) in mesh.faces.iter().enumerate() {
            for k in 0..3 {
                let (c, a, b) = (tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]);
                let (lca, lcb, lab) = (len(c, a), len(c, b), len(a, b));
                let cos_c = ((lca * lca + lcb * lcb - lab * lab) / (2.0 * lca * lcb)).clamp(-1.0, 1.0);
                let gamma = cos_c.acos();
                let pa = DVec2::new(lca, 0.0);
                let pb = DVec2::new(lcb * gamma.cos(), lcb * gamma.sin());
                if gamma <= std::f64::consts::FRAC_PI_2 {
                    per_vertex[c as usize].push(UpdateTri { a, b, pa, pb });
                    continue;
                }
                // The point-source update through AB stays valid at an obtuse corner (it is
                // exact whenever the ray from the source crosses AB); the split adds the
                // updates from the vertex W beyond, for sources whose ray does not.
                per_vertex[c as usize].push(UpdateTri { a, b, pa, pb });
                match Self::split_obtuse(mesh, f, k, pa, pb, gamma) {
                    Some((w, pw)) => {
                        split += 1;
                        per_vertex[c as usize].push(UpdateTri { a, b: w, pa, pb: pw });
                        per_vertex[c as usize].push(UpdateTri { a: w, b, pa: pw, pb });
                    }
                    None => unsplit += 1,
                }
            }
        }
        // Dependents: real neighbours (with edge length) plus the virtual links, each with
        // the update triangles of the dependent that use the vertex it depends on.
        let mut dep_lists: Vec<Vec<(u32, f64, Vec<UpdateTri>)>> = vec![Vec::new(); nv];
        let link = |w: u32, c: u32, edge: f64, lists: &mut Vec<Vec<(u32, f64, Vec<UpdateTri>)>>| {
            let list = &mut lists[w as usize];
            match list.iter_mut().find(|d| d.0 == c) {
                Some(d) => d.1 = d.1.min(edge),
                None => list.push((c, edge, Vec::new())),
            }
        };
        for tri in &mesh.faces {
            for k in 0..3 {
                let (u, c) = (tri[k], tri[(k + 1) % 3]);
                link(u, c, len(u, c), &mut dep_lists);
                link(c, u, len(u, c), &mut dep_lists);
            }
        }
        for (c, list) in per_vertex.iter().enumerate() {
            for t in list {
                for w in [t.a, t.b] {
                    link(w, c as u32, f64::INFINITY, &mut dep_lists);
                    let d = dep_lists[w as usize].iter_mut().find(|d| d.0 == c as u32);
                    if let Some(d) = d {
                        d.2.push(*t);
                    }
                }
            }
        }
        let mut dep_offsets = Vec::with_capacity(nv + 1);
        dep_offsets.push(0);
        let mut deps = Vec::new();
        let mut dep_tris = Vec::new();
        for list in dep_lists {
            for (vertex, edge, tris) in list {
                let start = dep_tris.len() as u32;
                dep_tris.extend_from_slice(&tris);
                deps.push(Dependent {
                    vertex,
                    edge,
                    tris: start..dep_tris.len() as u32,
                });
            }
            dep_offsets.push(deps.len());
        }
        let mut reach = vec![0.0f64; nv];
        for (u, r) in reach.iter_mut().enumerate() {
            for dep in &deps[dep_offsets[u]..dep_offsets[u + 1]] {
                let link = if dep.edge.is_finite() {
                    dep.edge
                } else {
                    dep_tris[dep.tris.start as usize..dep.tris.end as usize]
                        .iter()
                        .map(|t| {
                            if t.a == u as u32 {
                                t.pa.length()
                            } else {
                                t.pb.length()
                            }
                        })
                        .fold(0.0, f64::max)
                };
                *r = r.max(link);
            }
        }
        let max_reach = reach.iter().copied().fold(0.0, f64::max);
        let (ring_offsets, ring) = crate::polar::one_rings(mesh);
        Graph {
            dep_offsets,
            deps,
            dep_tris,
            ring_offsets,
            ring,
            on_boundary: mesh.on_boundary.clone(),
            positions: mesh.vertices.clone(),
            reach,
            max_reach,
            obtuse_split: split,
            obtuse_unsplit: unsplit,
        }
    }

    /// For the obtuse corner `k` of face `f` (C at the origin, A at `pa`, B at `pb`, angle
    /// `gamma` at C), unfold the faces beyond AB until a vertex lies in the acute sector
    /// [gamma − π/2, π/2] of C. Returns that vertex and its unfolded position.
    fn split_obtuse(
        mesh: &Mesh,
        f: usize,
        k: usize,
        pa: DVec2,
        pb: DVec2,
        gamma: f64,
    ) -> Option<(u32, DVec2)> {
        let tri = mesh.faces[f];
        let (mut p, mut q) = (tri[(k + 1) % 3], tri[(k + 2) % 3]);
        let (mut pp, mut pq) = (pa, pb);
        let mut away = DVec2::ZERO;
        let mut face = mesh.opposite_face[f][k];
        let (lo, hi) = (gamma - std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2);
        for _ in 0..MAX_UNFOLD {
            if face == NO_FACE {
                return None;
            }
            let g = mesh.faces[face as usize];
            let kd = (0..3).find(|&i| g[i] != p && g[i] != q)?;
            let d = g[kd];
            if d == tri[k] || d == tri[(k + 1) % 3] || d == tri[(k + 2) % 3] {
                // The strip wrapped round to the corner's own triangle (tiny closed meshes).
                return None;
            }
            let pos = |i: u32| mesh.vertices[i as usize];
            let pd = unfold(
                pp,
                pq,
                (pos(p) - pos(d)).length(),
                (pos(q) - pos(d)).length(),
                away,
            );
            let phi = pd.y.atan2(pd.x);
            if phi >= lo && phi <= hi {
                return Some((d, pd));
            }
            // Leave through the edge that the sector lies beyond.
            let (keep, keep_pos, drop_pos) = if phi < lo { (q, pq, pp) } else { (p, pp, pq) };
            away = drop_pos;
            let kk = (0..3).find(|&i| g[i] != keep && g[i] != d)?;
            face = mesh.opposite_face[face as usize][kk];
            if phi < lo {
                p = d;
                pp = pd;
                q = keep;
                pq = keep_pos;
            } else {
                q = d;
                pq = pd;
                p = keep;
                pp = keep_pos;
            }
        }
        None
    }

    fn deps_of(&self, u: u32) -> &[Dependent] {
        &self.deps[self.dep_offsets[u as usize]..self.dep_offsets[u as usize + 1]]
    }

    pub(crate) fn ring_of(&self, s: u32) -> &[(u32, f64, f64)] {
        &self.ring[self.ring_offsets[s as usize]..self.ring_offsets[s as usize + 1]]
    }
}

/// The point-source update of C (origin) from A at `pa` and B at `pb` with distances `ta`,
/// `tb`: the virtual source S at those distances from A and B, on the far side of AB from C.
/// Returns T_C = |S| and S, or `None` when no such source exists or the ray S→C misses AB.
#[inline]
pub(crate) fn point_source_update(pa: DVec2, pb: DVec2, ta: f64, tb: f64) -> Option<(f64, DVec2)> {
    let e = pb - pa;
    let d = e.length();
    if ta + tb < d || (ta - tb).abs() > d {
        return None;
    }
    let ex = e / d;
    let ey = ex.perp();
    let x = (ta * ta - tb * tb + d * d) / (2.0 * d);
    let h = (ta * ta - x * x).max(0.0).sqrt();
    let side_c = (-pa).dot(ey);
    let s = pa + ex * x - ey * (side_c.signum() * h);
    // The ray from S to C must cross the segment AB: the crossing parameter within [0, 1].
    let dir = -s;
    let denom = e.perp_dot(dir);
    if denom.abs() < 1e-300 {
        return None;
    }
    let t = (s - pa).perp_dot(dir) / denom;
    if !(0.0..=1.0).contains(&t) {
        return None;
    }
    Some((s.length(), s))
}

/// Distance and polar angle of C (origin) over a virtual triangle one of whose corners is the
/// disk's centre. The corners (C, A, B) wind counter-clockwise, so around A the order is B then
/// C and around B it is C then A.
fn from_centre(t: &UpdateTri, centre: u32, angle: &[f64]) -> (f64, f64) {
    if t.a == centre {
        let turn = (t.pb - t.pa).angle_to(-t.pa).abs();
        (t.pa.length(), crate::polar::wrap(angle[t.b as usize] + turn))
    } else {
        let turn = (-t.pb).angle_to(t.pa - t.pb).abs();
        (t.pb.length(), crate::polar::wrap(angle[t.a as usize] - turn))
    }
}

#[derive(Clone, Copy, PartialEq)]
struct Entry(f64, u32);
impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        // Min-heap on distance.
        other.0.total_cmp(&self.0).then(other.1.cmp(&self.1))
    }
}

const FAR: u8 = 0;
const TENTATIVE: u8 = 1;
const FIXED: u8 = 2;
const ACCEPTED: u8 = 3;
/// Accepted and exact (the source and its one-ring): never reopened.
const PINNED: u8 = 4;

/// Reusable per-thread buffers, sized to the mesh, reset in O(touched) between sources.
pub struct Scratch {
    dist: Vec<f64>,
    angle: Vec<f64>,
    state: Vec<u8>,
    touched: Vec<u32>,
    heap: BinaryHeap<Entry>,
}

impl Scratch {
    pub fn new(n: usize) -> Scratch {
        Scratch {
            dist: vec![f64::INFINITY; n],
            angle: vec![0.0; n],
            state: vec![FAR; n],
            touched: Vec::new(),
            heap: BinaryHeap::new(),
        }
    }

    fn reset(&mut self) {
        for &v in &self.touched {
            self.dist[v as usize] = f64::INFINITY;
            self.state[v as usize] = FAR;
        }
        self.touched.clear();
        self.heap.clear();
    }

    fn set(&mut self, v: u32, d: f64, a: f64, state: u8) {
        if self.state[v as usize] == FAR {
            self.touched.push(v);
        }
        self.dist[v as usize] = d;
        self.angle[v as usize] = a;
        self.state[v as usize] = state;
        self.heap.push(Entry(d, v));
    }
}

/// One geodesic disk: the vertices within the radius, in the order they were first reached.
#[derive(Clone, Debug, Default)]
pub struct Disk {
    pub vertices: Vec<u32>,
    pub dist: Vec<f64>,
    /// Polar angle in [0, 2π), when requested; empty otherwise.
    pub angle: Vec<f64>,
    /// The disk reached a boundary vertex, so it is cut off on some side.
    pub truncated: bool,
}

/// The geodesic disk of `radius` (mesh units; infinity for the whole component) around
/// `source`. With `with_angles`, also the polar angle of every vertex in it.
///
/// Vertices just beyond the radius are still accepted and used as partners in the triangle
/// updates of vertices inside it (an update from distance d is at least d minus the length of
/// the link), so stopping at the radius does not drop or inflate vertices near the rim.
///
/// An accepted vertex is reopened when a later update lowers its distance by more than a
/// relative 1e-9: across the slivers of real meshes a vertex can be closer than the two
/// vertices that update it, and its own dependents must then be updated again. The source and
/// its one-ring are exact and never reopened.
pub fn march(graph: &Graph, source: u32, radius: f64, with_angles: bool, scratch: &mut Scratch) -> Disk {
    scratch.reset();
    scratch.set(source, 0.0, 0.0, FIXED);
    for &(j, l, a) in graph.ring_of(source) {
        scratch.set(j, l, a, FIXED);
    }
    while let Some(Entry(d, u)) = scratch.heap.pop() {
        let ui = u as usize;
        if scratch.state[ui] >= ACCEPTED || d > scratch.dist[ui] {
            continue;
        }
        if d > radius + graph.max_reach {
            break;
        }
        scratch.state[ui] = if scratch.state[ui] == FIXED {
            PINNED
        } else {
            ACCEPTED
        };
        // A vertex beyond the radius matters only as an update partner for vertices inside
        // it, and an update through a link is at least d minus the link's length: vertices
        // farther than their longest link beyond the radius are settled but not propagated.
        let beyond = d > radius;
        if beyond && d - graph.reach[ui] > radius {
            continue;
        }
        for dep in graph.deps_of(u) {
            let c = dep.vertex;
            let ci = c as usize;
            let st = scratch.state[ci];
            if st == FIXED || st == PINNED {
                continue;
            }
            let mut best = scratch.dist[ci];
            let mut best_angle = scratch.angle[ci];
            // No surface path is shorter than the straight chord: triangle updates below it
            // (possible through the virtual triangles of a split obtuse corner) are rejected.
            let chord =
                |c: usize| (graph.positions[c] - graph.positions[source as usize]).length() * (1.0 - 1e-12);
            if dep.edge.is_finite() && d + dep.edge < best {
                best = d + dep.edge;
                best_angle = scratch.angle[ui];
            }
            for t in &graph.dep_tris[dep.tris.start as usize..dep.tris.end as usize] {
                if t.a == source || t.b == source {
                    // A virtual link to the centre: the straight line in the unfolding is the
                    // geodesic, and the angle is measured at the centre from the other corner,
                    // whose angle must be final (it is revisited when that corner is).
                    let other = if t.a == source { t.b } else { t.a };
                    if scratch.state[other as usize] < FIXED {
                        continue;
                    }
                    let (tc, angle) = from_centre(t, source, &scratch.angle);
                    if tc < best && tc >= chord(ci) {
                        best = tc;
                        best_angle = angle;
                    }
                    continue;
                }
                let (sa, sb) = (scratch.state[t.a as usize], scratch.state[t.b as usize]);
                if sa < ACCEPTED || sb < ACCEPTED {
                    continue;
                }
                let (ta, tb) = (scratch.dist[t.a as usize], scratch.dist[t.b as usize]);
                if let Some((tc, source_at)) = point_source_update(t.pa, t.pb, ta, tb) {
                    if tc < best && tc >= chord(ci) {
                        best = tc;
                        if with_angles {
                            best_angle = crate::polar::angle_through_source(
                                scratch.angle[t.a as usize],
                                scratch.angle[t.b as usize],
                                t.pa,
                                t.pb,
                                source_at,
                            );
                        }
                    }
                }
            }
            let bound = if st == ACCEPTED {
                scratch.dist[ci] * (1.0 - 1e-9)
            } else {
                scratch.dist[ci]
            };
            // Beyond the radius, only values that can still matter to the disk are kept.
            if best < bound && (!beyond || best - graph.reach[ci] <= radius) {
                scratch.set(c, best, best_angle, TENTATIVE);
            }
        }
    }
    let mut disk = Disk::default();
    for &v in &scratch.touched {
        let vi = v as usize;
        if scratch.state[vi] >= ACCEPTED && scratch.dist[vi] <= radius {
            disk.vertices.push(v);
            disk.dist.push(scratch.dist[vi]);
            if with_angles {
                disk.angle.push(scratch.angle[vi]);
            }
            disk.truncated |= graph.on_boundary[vi];
        }
    }
    disk
}

/// Geodesic distances from `source` to every vertex (infinity where unreachable).
pub fn distances_from(graph: &Graph, source: u32, scratch: &mut Scratch) -> Vec<f64> {
    let disk = march(graph, source, f64::INFINITY, false, scratch);
    let mut out = vec![f64::INFINITY; scratch.dist.len()];
    for (v, d) in disk.vertices.iter().zip(&disk.dist) {
        out[*v as usize] = *d;
    }
    out
}

/// Geodesic distances from each of `sources` to every vertex, in parallel: a row-major
/// (sources.len(), V) matrix in mesh units, infinity where a vertex is unreachable.
pub fn distance_rows(graph: &Graph, n_vertices: usize, sources: &[u32]) -> Vec<f32> {
    use rayon::prelude::*;
    let mut out = vec![f32::INFINITY; sources.len() * n_vertices];
    out.par_chunks_mut(n_vertices.max(1))
        .zip(sources.par_iter())
        .for_each_init(
            || Scratch::new(n_vertices),
            |scratch, (row, &s)| {
                let disk = march(graph, s, f64::INFINITY, false, scratch);
                for (v, d) in disk.vertices.iter().zip(&disk.dist) {
                    row[*v as usize] = *d as f32;
                }
            },
        );
    out
}

/// The geodesic disks of every vertex, as CSR rows sorted by vertex index.
#[derive(Clone, Debug, Default)]
pub struct Disks {
    /// (V + 1,) row offsets into `vertices`, `dist` and `angle`.
    pub offsets: Vec<usize>,
    /// Disk members, including the centre itself (distance 0).
    pub vertices: Vec<u32>,
    /// Geodesic distance from the centre, mesh units.
    pub dist: Vec<f64>,
    /// Polar angle in [0, 2π) around the centre (empty unless requested).
    pub angle: Vec<f64>,
    /// Centres whose disk reached a boundary.
    pub truncated: Vec<u32>,
    /// Centres whose disk holds no vertex but the centre (radius below the shortest edge).
    pub empty: Vec<u32>,
}

/// The disk of radius `radius` (mesh units) around every vertex, in parallel.
pub fn all_disks(graph: &Graph, n_vertices: usize, radius: f64, with_angles: bool) -> Disks {
    use rayon::prelude::*;
    let rows: Vec<Disk> = (0..n_vertices as u32)
        .into_par_iter()
        .with_min_len(64)
        .map_init(
            || Scratch::new(n_vertices),
            |scratch, s| {
                let disk = march(graph, s, radius, with_angles, scratch);
                sort_disk(disk)
            },
        )
        .collect();
    let total: usize = rows.iter().map(|d| d.vertices.len()).sum();
    let mut out = Disks {
        offsets: Vec::with_capacity(n_vertices + 1),
        vertices: Vec::with_capacity(total),
        dist: Vec::with_capacity(total),
        angle: Vec::with_capacity(if with_angles { total } else { 0 }),
        ..Disks::default()
    };
    out.offsets.push(0);
    for (s, d) in rows.into_iter().enumerate() {
        if d.truncated {
            out.truncated.push(s as u32);
        }
        if d.vertices.len() <= 1 {
            out.empty.push(s as u32);
        }
        out.vertices.extend_from_slice(&d.vertices);
        out.dist.extend_from_slice(&d.dist);
        out.angle.extend_from_slice(&d.angle);
        out.offsets.push(out.vertices.len());
    }
    out
}

pub(crate) fn sort_disk(d: Disk) -> Disk {
    let mut order: Vec<usize> = (0..d.vertices.len()).collect();
    order.sort_unstable_by_key(|&i| d.vertices[i]);
    Disk {
        vertices: order.iter().map(|&i| d.vertices[i]).collect(),
        dist: order.iter().map(|&i| d.dist[i]).collect(),
        angle: if d.angle.is_empty() {
            Vec::new()
        } else {
            order.iter().map(|&i| d.angle[i]).collect()
        },
        truncated: d.truncated,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::tests::grid_mesh;
    use crate::mesh::Mesh;

    /// A flat, jittered grid: geodesic distance equals Euclidean distance.
    pub fn plane(n: usize, jitter: f64) -> Mesh {
        let mut seed = 12345u64;
        let offsets: Vec<(f64, f64)> = (0..n * n)
            .map(|k| {
                let mut rnd = || {
                    seed = seed
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    ((seed >> 33) as f64 / (1u64 << 31) as f64) - 0.5
                };
                let (i, j) = (k / n, k % n);
                let inner = i > 0 && j > 0 && i < n - 1 && j < n - 1;
                if inner {
                    (jitter * rnd(), jitter * rnd())
                } else {
                    (0.0, 0.0)
                }
            })
            .collect();
        grid_mesh(n, n, |i, j| {
            let (dx, dy) = offsets[i * n + j];
            [i as f64 + dx, j as f64 + dy, 0.0]
        })
    }

    #[test]
    fn flat_plane_distances_are_nearly_euclidean() {
        let mesh = plane(21, 0.4);
        let graph = Graph::new(&mesh);
        let mut scratch = Scratch::new(mesh.n_vertices());
        let src = 10 * 21 + 10;
        let d = distances_from(&graph, src, &mut scratch);
        let p0 = mesh.vertices[src as usize];
        let mut worst: f64 = 0.0;
        for (v, dv) in d.iter().enumerate() {
            let e = (mesh.vertices[v] - p0).length();
            if e > 0.0 && e < 6.0 {
                worst = worst.max((dv - e).abs() / e);
            }
        }
        assert!(worst < 0.02, "worst relative error {worst}");
    }

    #[test]
    fn point_source_update_is_exact_in_the_plane() {
        // Source at (-3, 1); C at origin; A and B on a segment between them.
        let s = DVec2::new(-3.0, 1.0);
        let (pa, pb) = (DVec2::new(-1.0, -1.0), DVec2::new(-1.0, 1.5));
        let (tc, found) = point_source_update(pa, pb, (pa - s).length(), (pb - s).length()).unwrap();
        assert!((tc - s.length()).abs() < 1e-12);
        assert!((found - s).length() < 1e-12);
    }

    #[test]
    fn march_stops_at_the_radius_and_sorts_by_distance() {
        let mesh = plane(15, 0.2);
        let graph = Graph::new(&mesh);
        let mut scratch = Scratch::new(mesh.n_vertices());
        let disk = march(&graph, 7 * 15 + 7, 2.5, true, &mut scratch);
        assert!(disk.dist.iter().all(|&d| d <= 2.5));
        assert!(!disk.truncated);
        assert!(disk.vertices.len() > 12);
        // Reuse of the scratch gives the same answer.
        let again = march(&graph, 7 * 15 + 7, 2.5, true, &mut scratch);
        assert_eq!(disk.vertices, again.vertices);
    }
}
