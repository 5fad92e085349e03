"""shapecorr_rs: the geometry core of shapecorr.

Validated meshes (:class:`Mesh`, :func:`validate_mesh`, :func:`repair_mesh`,
:func:`load_mesh`), local geodesic distances and polar coordinates by fast marching,
sparse GCNN patch operators (:class:`PatchOperator`) and SHOT descriptors, computed in
parallel in Rust with the GIL released.
"""

from .errors import MeshError, MeshIssue, MeshReadError, OperatorTooLarge
from .mesh import GeodesicPolar, Mesh, RepairReport, Shot, repair_mesh, validate_mesh
from .mesh_io import load_mesh, read_mesh_arrays
from .patch import PatchOperator

__all__ = [
    "GeodesicPolar",
    "Mesh",
    "MeshError",
    "MeshIssue",
    "MeshReadError",
    "OperatorTooLarge",
    "PatchOperator",
    "RepairReport",
    "Shot",
    "load_mesh",
    "read_mesh_arrays",
    "repair_mesh",
    "validate_mesh",
]
