//! Criterion benchmarks of the geometry core on FAUST `tr_reg_000` (synthetic fallback):
//! fast-marching graph, local geodesic disks at 1/3/5 % of the geodesic diameter, the soft and
//! barycentric patch operators at 1 % and SHOT-544. The Python peers (tvb-gdist, lagrange DGPC,
//! potpourri3d) are timed on the same mesh by `benches/timing/peers.py`.

use criterion::{criterion_group, criterion_main, Criterion};
use shapecorr_rs::diameter::geodesic_diameter;
use shapecorr_rs::fast_marching::{all_disks, Graph};
use shapecorr_rs::mesh::{Accept, Mesh};
use shapecorr_rs::patch::{patch_operator, Interpolation, PatchParams};
use shapecorr_rs::shot::{shot, ShotParams};
use std::hint::black_box;

#[path = "support/bench_mesh.rs"]
mod bench_mesh;

fn geometry(c: &mut Criterion) {
    let data = bench_mesh::bench_mesh();
    let mesh = Mesh::new(&data.vertices, &data.faces, Accept::default()).expect("bench mesh is valid");
    let graph = Graph::new(&mesh);
    let n = mesh.n_vertices();
    let diameter = geodesic_diameter(&mesh, &graph, 10);
    eprintln!("{}: {} vertices, geodesic diameter {:.4}", data.name, n, diameter);

    let mut g = c.benchmark_group(data.name.clone());
    g.sample_size(10);
    g.bench_function("validate + graph", |b| {
        b.iter(|| {
            let m = Mesh::new(&data.vertices, &data.faces, Accept::default()).unwrap();
            black_box(Graph::new(&m))
        })
    });
    g.bench_function("geodesic diameter (10 samples)", |b| {
        b.iter(|| geodesic_diameter(&mesh, &graph, 10))
    });
    for rel in [0.01, 0.03, 0.05] {
        g.bench_function(format!("local geodesics {:.0}%", rel * 100.0), |b| {
            b.iter(|| black_box(all_disks(&graph, n, rel * diameter, false)))
        });
    }
    g.bench_function("geodesic polar 1%", |b| {
        b.iter(|| black_box(all_disks(&graph, n, 0.01 * diameter, true)))
    });
    for (name, interpolation) in [
        ("soft", Interpolation::SOFT),
        ("barycentric", Interpolation::Barycentric),
        ("toolbox", Interpolation::TOOLBOX),
    ] {
        let params = PatchParams {
            n_rho: 5,
            n_theta: 16,
            radius: 0.01 * diameter,
            interpolation,
            max_entries: None,
        };
        let op = patch_operator(&mesh, &graph, &params).unwrap();
        let bytes = op.data.len() * 4 + op.indices.len() * 4 + op.indptr.len() * 4;
        eprintln!(
            "{name} patch operator 1%: nnz {}, {:.2} MB",
            op.data.len(),
            bytes as f64 / 1e6
        );
        g.bench_function(format!("{name} patch operator 1%"), |b| {
            b.iter(|| black_box(patch_operator(&mesh, &graph, &params).unwrap()))
        });
    }
    let shot_params = ShotParams {
        radius: 0.05 * diameter,
        n_bins: 16,
    };
    g.bench_function("SHOT-544 at 5%", |b| {
        b.iter(|| black_box(shot(&mesh, &shot_params).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, geometry);
criterion_main!(benches);
