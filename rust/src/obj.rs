//! Wavefront OBJ input through `tobj`, triangulating polygons, in the file's vertex order.
//!
//! tobj renumbers vertices in order of first use by a face and drops unused ones. Ground truth
//! in correspondence benchmarks is given by vertex index, and an unused vertex is something
//! validation must see, so the file's `v` records are read in order as well and tobj's
//! vertices are mapped back onto them by their (identically parsed) coordinates.

use std::collections::HashMap;

/// Errors reading an OBJ file.
#[derive(Debug, thiserror::Error)]
pub enum ObjError {
    #[error("cannot read OBJ file {path}: {source}")]
    Load { path: String, source: tobj::LoadError },
    #[error("cannot read OBJ file {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("OBJ file {path} holds no triangles")]
    NoMesh { path: String },
    #[error("OBJ file {path}: a face uses a vertex whose position is not among the file's `v` records")]
    Unmatched { path: String },
}

fn file_positions(text: &str) -> Vec<[f32; 3]> {
    text.lines()
        .filter_map(|l| l.trim_start().strip_prefix("v "))
        .map(|rest| {
            let mut it = rest
                .split_whitespace()
                .map(|t| t.parse::<f32>().unwrap_or(f32::NAN));
            [
                it.next().unwrap_or(f32::NAN),
                it.next().unwrap_or(f32::NAN),
                it.next().unwrap_or(f32::NAN),
            ]
        })
        .collect()
}

/// Vertices (V, 3) in file order and triangles (F, 3) of all objects in the file.
#[allow(clippy::type_complexity)]
pub fn load_obj(path: &str) -> Result<(Vec<[f64; 3]>, Vec<[i64; 3]>), ObjError> {
    let text = std::fs::read_to_string(path).map_err(|source| ObjError::Io {
        path: path.into(),
        source,
    })?;
    let options = tobj::LoadOptions {
        triangulate: true,
        ignore_points: true,
        ignore_lines: true,
        ..Default::default()
    };
    let (models, _) = tobj::load_obj_buf(&mut text.as_bytes(), &options, |_| {
        Err(tobj::LoadError::OpenFileFailed) // materials are not needed
    })
    .map_err(|source| ObjError::Load {
        path: path.into(),
        source,
    })?;
    let positions = file_positions(&text);
    // Each coordinate triple → the first file vertex that carries it. Coincident vertices
    // (a broken mesh anyway) resolve to the first; the others then show up as unreferenced.
    let mut by_bits: HashMap<[u32; 3], usize> = HashMap::new();
    for (i, p) in positions.iter().enumerate() {
        by_bits.entry(p.map(f32::to_bits)).or_insert(i);
    }
    let mut faces = Vec::new();
    for m in &models {
        let mesh = &m.mesh;
        let mut to_file: Vec<usize> = Vec::with_capacity(mesh.positions.len() / 3);
        for p in mesh.positions.chunks_exact(3) {
            let key = [p[0].to_bits(), p[1].to_bits(), p[2].to_bits()];
            let slot = by_bits.get(&key).copied();
            to_file.push(slot.ok_or_else(|| ObjError::Unmatched { path: path.into() })?);
        }
        faces.extend(mesh.indices.chunks_exact(3).map(|t| {
            [
                to_file[t[0] as usize] as i64,
                to_file[t[1] as usize] as i64,
                to_file[t[2] as usize] as i64,
            ]
        }));
    }
    if faces.is_empty() {
        return Err(ObjError::NoMesh { path: path.into() });
    }
    let vertices = positions.iter().map(|p| p.map(f64::from)).collect();
    Ok((vertices, faces))
}
