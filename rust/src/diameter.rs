//! Geodesic diameter, estimated as the original GCNN toolbox does: farthest-point samples,
//! each followed by a full fast-marching pass, and the largest distance seen.
//!
//! The estimate is a lower bound of the true diameter that is tight in practice for the
//! elongated shapes of the benchmarks (people, animals); it is what every relative radius is
//! measured in.

use crate::fast_marching::{distances_from, Graph, Scratch};

/// Largest geodesic distance found from `samples` (≥ 1) farthest-point samples, starting at
/// vertex 0, in mesh units. Unreachable vertices (other components) are ignored.
pub fn geodesic_diameter(graph: &Graph, n_vertices: usize, samples: usize) -> f64 {
    let mut scratch = Scratch::new(n_vertices);
    let mut nearest = vec![f64::INFINITY; n_vertices];
    let mut source = 0u32;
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
    use crate::mesh::{Accept, Mesh};

    #[test]
    fn diameter_of_a_long_strip() {
        let (nx, ny) = (41usize, 5usize);
        let mut v = Vec::new();
        for i in 0..nx {
            for j in 0..ny {
                v.push([i as f64 * 0.5, j as f64 * 0.5, 0.0]);
            }
        }
        let mut f = Vec::new();
        for i in 0..nx - 1 {
            for j in 0..ny - 1 {
                let a = (i * ny + j) as i64;
                let (b, c, d) = (a + ny as i64, a + 1, a + ny as i64 + 1);
                f.push([a, b, d]);
                f.push([a, d, c]);
            }
        }
        let mesh = Mesh::new(&v, &f, Accept::default()).unwrap();
        let g = Graph::new(&mesh);
        let d = geodesic_diameter(&g, mesh.n_vertices(), 4);
        let exact = (20.0f64 * 20.0 + 2.0 * 2.0).sqrt();
        assert!((d - exact).abs() / exact < 0.01, "{d} vs {exact}");
    }
}
