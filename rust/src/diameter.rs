//! Geodesic diameter, estimated as the original GCNN toolbox does: farthest-point samples,
//! each followed by a full fast-marching pass, and the largest distance seen.
//!
//! The estimate is a lower bound of the true diameter that is tight in practice for the
//! elongated shapes of the benchmarks (people, animals); it is what every relative radius is
//! measured in.

use crate::fast_marching::{distances_from, Graph, Scratch};
use crate::mesh::Mesh;

/// Largest geodesic distance found from `samples` (≥ 1) farthest-point samples, in mesh units.
/// Unreachable vertices (other components) are ignored. The first sample is the vertex
/// farthest from the centroid, so the estimate does not depend on the order of the vertices.
pub fn geodesic_diameter(mesh: &Mesh, graph: &Graph, samples: usize) -> f64 {
    let n_vertices = mesh.n_vertices();
    let mut scratch = Scratch::new(n_vertices);
    let mut nearest = vec![f64::INFINITY; n_vertices];
    let centroid = mesh.vertices.iter().sum::<glam::DVec3>() / n_vertices as f64;
    let mut source = (0..n_vertices)
        .max_by(|&a, &b| {
            let (da, db) = (
                mesh.vertices[a].distance_squared(centroid),
                mesh.vertices[b].distance_squared(centroid),
            );
            da.total_cmp(&db).then(b.cmp(&a))
        })
        .unwrap_or(0) as u32;
    let mut diameter: f64 = 0.0;
    for _ in 0..samples.max(1) {
        let d = distances_from(graph, source, &mut scratch);
        for (v, &dv) in d.iter().enumerate() {
            if dv.is_finite() {
                diameter = diameter.max(dv);
                nearest[v] = nearest[v].min(dv);
            }
        }
        // Next sample: the vertex farthest from all samples so far, within reach.
        let next = nearest
            .iter()
            .enumerate()
            .filter(|(_, d)| d.is_finite())
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(v, _)| v as u32);
        match next {
            Some(v) if nearest[v as usize] > 0.0 => source = v,
            _ => break,
        }
    }
    diameter
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::tests::grid_mesh;

    #[test]
    fn diameter_of_a_long_strip() {
        let (nx, ny) = (41usize, 5usize);
        let mesh = grid_mesh(nx, ny, |i, j| [i as f64 * 0.5, j as f64 * 0.5, 0.0]);
        let g = Graph::new(&mesh);
        let d = geodesic_diameter(&mesh, &g, 4);
        let exact = (20.0f64 * 20.0 + 2.0 * 2.0).sqrt();
        assert!((d - exact).abs() / exact < 0.01, "{d} vs {exact}");
    }
}
