//! Wavefront OBJ input through `tobj`, triangulating polygons, in the file's vertex order.
//!
//! tobj renumbers vertices in order of first use by a face and drops unused ones. Ground truth
//! in correspondence benchmarks is given by vertex index, and an unused vertex is something
//! validation must see, so the file's `v` records are read in order as well and tobj's
//! vertices are mapped back onto them by their coordinates, parsed identically in f64. A file
//! with two `v` records at the same position cannot be mapped that way; it is reported as
//! [`ObjError::Coincident`] (the Python layer then reads it with trimesh, keeping order).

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
    #[error("OBJ file {path}: vertices {first} and {second} are at the same position")]
    Coincident {
        path: String,
        first: usize,
        second: usize,
    },
}

fn file_positions(text: &str) -> Vec<[f64; 3]> {
    text.lines()
        .filter_map(|l| {
            let mut tokens = l.split_whitespace();
            (tokens.next() == Some("v")).then_some(tokens)
        })
        .map(|mut tokens| {
            let mut next = || {
                tokens
                    .next()
                    .and_then(|t| t.parse::<f64>().ok())
                    .unwrap_or(f64::NAN)
            };
            [next(), next(), next()]
        })
        .collect()
}

/// Vertices (V, 3) in file order and triangles (F, 3) of all objects in the file.
#[allow(clippy::type_complexity)]
pub fn load_obj(path: &str) -> Result<(Vec<[f64; 3]>, Vec<[i64; 3]>), ObjError> {
    let bytes = std::fs::read(path).map_err(|source| ObjError::Io {
        path: path.into(),
        source,
    })?;
    // Comments in other encodings must not make the file unreadable.
    let text = String::from_utf8_lossy(&bytes);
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
    let mut by_bits: HashMap<[u64; 3], usize> = HashMap::with_capacity(positions.len());
    for (i, p) in positions.iter().enumerate() {
        if let Some(&first) = by_bits.get(&p.map(f64::to_bits)) {
            return Err(ObjError::Coincident {
                path: path.into(),
                first,
                second: i,
            });
        }
        by_bits.insert(p.map(f64::to_bits), i);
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
    let vertices = positions;
    Ok((vertices, faces))
}
