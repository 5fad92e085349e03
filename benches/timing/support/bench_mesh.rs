//! The mesh the Rust benches run on: FAUST `tr_reg_000` from the shared data (binary PLY with
//! float32 x y z and `list uchar int` faces, the layout of that file), or a synthetic bumpy
//! sphere of similar size when the data is absent. Bench support only: the library reads mesh
//! files through trimesh (PLY, OFF) and tobj (OBJ).

use std::io::Read;
use std::path::PathBuf;

pub struct BenchMesh {
    pub name: String,
    pub vertices: Vec<[f64; 3]>,
    pub faces: Vec<[i64; 3]>,
}

fn data_root() -> PathBuf {
    std::env::var_os("SHAPECORR_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"))
}

fn read_faust_ply(path: &std::path::Path) -> Option<BenchMesh> {
    let mut bytes = Vec::new();
    std::fs::File::open(path).ok()?.read_to_end(&mut bytes).ok()?;
    let end = bytes.windows(11).position(|w| w == b"end_header\n")? + 11;
    let header = std::str::from_utf8(&bytes[..end]).ok()?;
    let count = |element: &str| -> Option<usize> {
        header.lines().find_map(|l| {
            l.strip_prefix(&format!("element {element} "))?
                .trim()
                .parse()
                .ok()
        })
    };
    let (nv, nf) = (count("vertex")?, count("face")?);
    if !header.contains("binary_little_endian") || header.matches("property float").count() != 3 {
        return None;
    }
    let mut at = end;
    let f32_at = |at: &mut usize| {
        let v = f32::from_le_bytes(bytes[*at..*at + 4].try_into().unwrap());
        *at += 4;
        v
    };
    let vertices = (0..nv)
        .map(|_| [0; 3].map(|_: i32| f32_at(&mut at) as f64))
        .collect();
    let mut faces = Vec::with_capacity(nf);
    for _ in 0..nf {
        if bytes[at] != 3 {
            return None;
        }
        at += 1;
        let mut t = [0i64; 3];
        for c in &mut t {
            *c = i32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as i64;
            at += 4;
        }
        faces.push(t);
    }
    Some(BenchMesh {
        name: "FAUST tr_reg_000".into(),
        vertices,
        faces,
    })
}

/// A latitude–longitude sphere with bumps, about `n` × `n` vertices, closed with two poles.
fn synthetic(n: usize) -> BenchMesh {
    let mut vertices = vec![[0.0, 0.0, 1.0]];
    for i in 1..n {
        let phi = std::f64::consts::PI * i as f64 / n as f64;
        for j in 0..n {
            let th = std::f64::consts::TAU * j as f64 / n as f64;
            let r = 1.0 + 0.1 * (3.0 * th).sin() * (2.0 * phi).sin();
            vertices.push([r * phi.sin() * th.cos(), r * phi.sin() * th.sin(), r * phi.cos()]);
        }
    }
    vertices.push([0.0, 0.0, -1.0]);
    let ring = |i: usize, j: usize| (1 + (i - 1) * n + j % n) as i64;
    let south = vertices.len() as i64 - 1;
    let mut faces = Vec::new();
    for j in 0..n {
        faces.push([0, ring(1, j), ring(1, j + 1)]);
        faces.push([south, ring(n - 1, j + 1), ring(n - 1, j)]);
    }
    for i in 1..n - 1 {
        for j in 0..n {
            faces.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
            faces.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
        }
    }
    BenchMesh {
        name: format!("synthetic bumpy sphere ({} vertices)", vertices.len()),
        vertices,
        faces,
    }
}

pub fn bench_mesh() -> BenchMesh {
    let path = data_root().join("MPI-FAUST/training/registrations/tr_reg_000.ply");
    read_faust_ply(&path).unwrap_or_else(|| {
        eprintln!(
            "{} not found: benchmarking a synthetic mesh instead",
            path.display()
        );
        synthetic(83)
    })
}
