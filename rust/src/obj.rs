//! Wavefront OBJ input through `tobj`, triangulating polygons and keeping vertex order.

/// Errors reading an OBJ file.
#[derive(Debug, thiserror::Error)]
pub enum ObjError {
    #[error("cannot read OBJ file {path}: {source}")]
    Load { path: String, source: tobj::LoadError },
    #[error("OBJ file {path} holds no mesh")]
    NoMesh { path: String },
}

/// Vertices (V, 3) and triangles (F, 3) of all objects in the file, concatenated.
#[allow(clippy::type_complexity)]
pub fn load_obj(path: &str) -> Result<(Vec<[f64; 3]>, Vec<[i64; 3]>), ObjError> {
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ..Default::default()
    };
    let (models, _) = tobj::load_obj(path, &options).map_err(|source| ObjError::Load {
        path: path.to_string(),
        source,
    })?;
    if models.is_empty() {
        return Err(ObjError::NoMesh {
            path: path.to_string(),
        });
    }
    let mut vertices = Vec::new();
    let mut faces = Vec::new();
    for m in models {
        let base = vertices.len() as i64;
        let mesh = m.mesh;
        vertices.extend(
            mesh.positions
                .chunks_exact(3)
                .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]),
        );
        faces.extend(
            mesh.indices
                .chunks_exact(3)
                .map(|t| [base + t[0] as i64, base + t[1] as i64, base + t[2] as i64]),
        );
    }
    Ok((vertices, faces))
}
