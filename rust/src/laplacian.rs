//! The cotangent Laplace–Beltrami operator of a triangle mesh (Pinkall & Polthier 1993) and
//! its lumped mass matrix, for the spectral descriptors (HKS, WKS, geometry vector).
//!
//! Stiffness S is symmetric positive semi-definite, S_ij = −½ (cot α_ij + cot β_ij) for an
//! edge ij with opposite angles α, β, and S_ii = −Σ_j S_ij; rows sum to zero. The mass is
//! lumped: `Barycentric` gives a third of each incident face's area, `Voronoi` the mixed
//! Voronoi area of Meyer et al. 2003 (obtuse triangles split by the midpoint rule). The
//! generalised eigenproblem S φ = λ M φ is solved in Python with scipy.

use crate::mesh::Mesh;
use glam::DVec3;

/// How vertex areas are lumped into the diagonal mass matrix.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MassKind {
    Barycentric,
    Voronoi,
}

/// Stiffness as COO triplets with duplicates summed by the consumer (scipy does), and the
/// diagonal mass (V,). Units: stiffness dimensionless, mass in area units.
pub struct Laplacian {
    pub rows: Vec<i32>,
    pub cols: Vec<i32>,
    pub values: Vec<f64>,
    pub mass: Vec<f64>,
}

/// cot of the angle between `u` and `v`.
fn cot(u: DVec3, v: DVec3) -> f64 {
    let cross = u.cross(v).length();
    if cross == 0.0 {
        0.0 // degenerate corner: contributes nothing (validated meshes have none)
    } else {
        u.dot(v) / cross
    }
}

pub fn laplacian(mesh: &Mesh, mass: MassKind) -> Laplacian {
    let n = mesh.n_vertices();
    let nf = mesh.faces.len();
    let mut out = Laplacian {
        rows: Vec::with_capacity(12 * nf),
        cols: Vec::with_capacity(12 * nf),
        values: Vec::with_capacity(12 * nf),
        mass: vec![0.0; n],
    };
    let p = |i: u32| mesh.vertices[i as usize];
    for &tri in &mesh.faces {
        let [a, b, c] = tri;
        let (pa, pb, pc) = (p(a), p(b), p(c));
        // Corner k's cotangent weights the opposite edge.
        let cots = [
            cot(pb - pa, pc - pa),
            cot(pc - pb, pa - pb),
            cot(pa - pc, pb - pc),
        ];
        for k in 0..3 {
            let (i, j) = (tri[(k + 1) % 3] as i32, tri[(k + 2) % 3] as i32);
            let w = 0.5 * cots[k];
            out.rows.extend_from_slice(&[i, j, i, j]);
            out.cols.extend_from_slice(&[j, i, i, j]);
            out.values.extend_from_slice(&[-w, -w, w, w]);
        }
        let area = 0.5 * (pb - pa).cross(pc - pa).length();
        match mass {
            MassKind::Barycentric => {
                for v in tri {
                    out.mass[v as usize] += area / 3.0;
                }
            }
            MassKind::Voronoi => {
                let pos = [pa, pb, pc];
                let obtuse = (0..3).find(|&k| cots[k] < 0.0);
                for k in 0..3 {
                    let v = tri[k] as usize;
                    out.mass[v] += match obtuse {
                        // Meyer et al.: half the area at the obtuse corner, a quarter elsewhere.
                        Some(o) if o == k => area / 2.0,
                        Some(_) => area / 4.0,
                        None => {
                            // ⅛ (|e_ik|² cot at j + |e_ij|² cot at k) for the two edges at k.
                            let (j, l) = ((k + 1) % 3, (k + 2) % 3);
                            let (e_j, e_l) = (pos[j] - pos[k], pos[l] - pos[k]);
                            (e_j.length_squared() * cots[l] + e_l.length_squared() * cots[j]) / 8.0
                        }
                    };
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::tests::grid_mesh;

    fn apply(l: &Laplacian, f: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; f.len()];
        for ((&r, &c), &v) in l.rows.iter().zip(&l.cols).zip(&l.values) {
            out[r as usize] += v * f[c as usize];
        }
        out
    }

    #[test]
    fn linear_functions_are_harmonic_inside_a_plane_and_masses_tile_the_area() {
        let mesh = grid_mesh(9, 9, |i, j| {
            let shift = if (i + j) % 3 == 0 { 0.2 } else { 0.0 };
            [i as f64 + shift, j as f64 - 0.5 * shift, 0.0]
        });
        for kind in [MassKind::Barycentric, MassKind::Voronoi] {
            let l = laplacian(&mesh, kind);
            let f: Vec<f64> = mesh.vertices.iter().map(|p| 2.0 * p.x - p.y + 3.0).collect();
            let lf = apply(&l, &f);
            for (v, value) in lf.iter().enumerate() {
                if !mesh.on_boundary[v] {
                    assert!(value.abs() < 1e-12, "{value}");
                }
            }
            let ones = apply(&l, &vec![1.0; f.len()]);
            assert!(ones.iter().all(|x| x.abs() < 1e-12));
            let total: f64 = l.mass.iter().sum();
            assert!((total - mesh.area()).abs() < 1e-9 * mesh.area(), "{kind:?}");
        }
    }
}
