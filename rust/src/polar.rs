//! Geodesic polar coordinates: the angle of every vertex of a geodesic disk in a local polar
//! system around its centre.
//!
//! We follow Melvær & Reimers, "Geodesic polar coordinates on polygonal meshes" (DGPC, 2012):
//! the angles of the centre's one-ring are its corner angles accumulated counter-clockwise
//! (seen from outside, i.e. along the face winding) from an arbitrary first spoke and scaled
//! to sum to 2π at interior vertices; every later vertex takes the angle of the ray from the
//! virtual point source through it, interpolated between the two vertices that updated it
//! ([`crate::fast_marching::point_source_update`]), or the angle of the vertex it was reached
//! through along an edge. We prefer this to the ray unfolding of the original GCNN toolbox
//! because it gives an angle to every vertex of the disk from the same front that gives the
//! distance, with no rays to trace and no vertex left without an angle.

use crate::mesh::Mesh;
use glam::DVec2;
use std::f64::consts::TAU;

/// For every vertex, its one-ring in counter-clockwise order as (neighbour, edge length,
/// polar angle in [0, 2π)), CSR-packed. Interior fans are scaled to 2π; boundary fans start
/// at the boundary spoke and keep their true angles.
pub(crate) fn one_rings(mesh: &Mesh) -> (Vec<usize>, Vec<(u32, f64, f64)>) {
    let n = mesh.n_vertices();
    let mut offsets = Vec::with_capacity(n + 1);
    offsets.push(0);
    let mut ring = Vec::new();
    let pos = |i: u32| mesh.vertices[i as usize];
    for s in 0..n {
        // Each incident face as (first spoke, second spoke, corner angle at s).
        let spokes: Vec<(u32, u32, f64)> = mesh
            .faces_of(s)
            .iter()
            .map(|&f| {
                let t = mesh.faces[f as usize];
                let k = t.iter().position(|&v| v as usize == s).unwrap_or(0);
                let (a, b) = (t[(k + 1) % 3], t[(k + 2) % 3]);
                let (ea, eb) = (pos(a) - mesh.vertices[s], pos(b) - mesh.vertices[s]);
                (a, b, ea.angle_between(eb))
            })
            .collect();
        // Start at a spoke that no face ends on (the boundary), else anywhere.
        let start = spokes
            .iter()
            .position(|&(a, _, _)| !spokes.iter().any(|&(_, b, _)| b == a))
            .unwrap_or(0);
        let interior = !mesh.on_boundary[s];
        let mut fan: Vec<(u32, f64)> = Vec::with_capacity(spokes.len() + 1);
        let mut used = vec![false; spokes.len()];
        let mut cur = start;
        let mut acc = 0.0;
        for _ in 0..spokes.len() {
            used[cur] = true;
            let (a, b, angle) = spokes[cur];
            fan.push((a, acc));
            acc += angle;
            match spokes
                .iter()
                .enumerate()
                .position(|(i, &(a2, _, _))| a2 == b && !used[i])
            {
                Some(next) => cur = next,
                None => {
                    if !interior {
                        fan.push((b, acc));
                    }
                    break;
                }
            }
        }
        let scale = if interior && acc > 0.0 { TAU / acc } else { 1.0 };
        for (v, a) in fan {
            let len = (pos(v) - mesh.vertices[s]).length();
            ring.push((v, len, wrap(a * scale)));
        }
        offsets.push(ring.len());
    }
    (offsets, ring)
}

/// Polar angle of C (the origin of the unfolding) reached by the ray from the virtual point
/// source S through the edge AB, interpolated between θ_A and θ_B by the angle at S as in
/// DGPC. The arc from θ_A to θ_B is the one closer to the signed turn from S→A to S→B (the
/// unfolding keeps the surface's orientation), not blindly the shorter one: next to very short
/// edges AB can span more than half a turn seen from the centre, and the shorter arc then runs
/// the wrong way round.
#[inline]
pub(crate) fn angle_through_source(theta_a: f64, theta_b: f64, pa: DVec2, pb: DVec2, s: DVec2) -> f64 {
    let turn_ab = (pa - s).angle_to(pb - s);
    let turn_ac = (pa - s).angle_to(-s);
    let short = angle_difference(theta_b, theta_a);
    let long = if short > 0.0 { short - TAU } else { short + TAU };
    let arc = if (short - turn_ab).abs() <= (long - turn_ab).abs() {
        short
    } else {
        long
    };
    let alpha = if turn_ab.abs() > 1e-12 {
        (turn_ac / turn_ab).clamp(0.0, 1.0)
    } else {
        0.5
    };
    wrap(theta_a + alpha * arc)
}

/// `a` wrapped into [0, 2π) (`rem_euclid` alone can round a tiny negative angle up to 2π).
#[inline]
pub(crate) fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w >= TAU {
        0.0
    } else {
        w
    }
}

/// Smallest signed difference `a - b` of two angles, in (−π, π].
pub fn angle_difference(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(TAU);
    if d > std::f64::consts::PI {
        d - TAU
    } else {
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fast_marching::{all_disks, Graph};
    use crate::mesh::tests::grid_mesh;

    #[test]
    fn angle_through_a_virtual_source_is_exact_in_the_plane() {
        // Centre of the disk at `s` (polar angle measured there); C at the origin.
        let s = DVec2::new(-2.0, -1.0);
        let polar = |p: DVec2| (p - s).y.atan2((p - s).x).rem_euclid(TAU);
        let (pa, pb) = (DVec2::new(-1.0, 0.5), DVec2::new(0.5, -1.2));
        let got = angle_through_source(polar(pa) + 1.0, polar(pb) + 1.0, pa, pb, s);
        assert!(angle_difference(got, polar(DVec2::ZERO) + 1.0).abs() < 1e-12);
    }

    #[test]
    fn polar_angles_on_a_plane_match_atan2_up_to_rotation() {
        let n = 25usize;
        let mesh = grid_mesh(n, n, |i, j| {
            let jit = if i % 2 == 1 { 0.3 } else { 0.0 };
            [i as f64 + 0.1 * ((j * 7 % 5) as f64) * jit, j as f64, 0.0]
        });
        let graph = Graph::new(&mesh);
        let disks = all_disks(&graph, mesh.n_vertices(), 5.0, true);
        let c = 12 * n + 12;
        let row = disks.offsets[c]..disks.offsets[c + 1];
        let p0 = mesh.vertices[c];
        // Align by the first spoke, then compare every vertex.
        let mut offsets = Vec::new();
        for k in row.clone() {
            let d = mesh.vertices[disks.vertices[k] as usize] - p0;
            if d.length() > 0.5 {
                // The winding (a, b, d) is counter-clockwise seen from +z, like atan2.
                offsets.push(angle_difference(disks.angle[k], d.y.atan2(d.x)));
            }
        }
        let (s, co) = offsets
            .iter()
            .fold((0.0, 0.0), |(s, c), o| (s + o.sin(), c + o.cos()));
        let mean = f64::atan2(s, co);
        let worst = offsets
            .iter()
            .map(|o| angle_difference(*o, mean).abs())
            .fold(0.0, f64::max);
        assert!(worst < 0.08, "worst angular deviation {worst} rad");
    }
}
