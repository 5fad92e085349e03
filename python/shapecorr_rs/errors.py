"""Exceptions raised for bad input: they say what is wrong, where, and what can be done."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class MeshIssue:
    """One kind of problem found in a mesh.

    kind: the documented name (``non_finite``, ``index_out_of_range``, ``degenerate_face``,
        ``duplicate_face``, ``non_manifold_edge``, ``non_manifold_vertex``,
        ``inconsistent_orientation``, ``unreferenced_vertex``, ``multiple_components``,
        ``boundary``, ``empty``; and ``scale``, coordinates too large or too small for the
        geometry, which :class:`~shapecorr_rs.Mesh` checks after the others).
    index: the first offending vertex or face (see ``on_face``).
    count: how many vertices, faces or components are affected.
    """

    kind: str
    index: int
    count: int
    message: str

    FACE_KINDS = frozenset(
        {
            "index_out_of_range",
            "degenerate_face",
            "duplicate_face",
            "non_manifold_edge",
            "inconsistent_orientation",
        }
    )

    @property
    def on_face(self) -> bool:
        """Whether ``index`` is a face index (otherwise a vertex index)."""
        return self.kind in self.FACE_KINDS

    @property
    def repairable(self) -> bool:
        """Whether :func:`shapecorr_rs.repair_mesh` fixes this kind of problem."""
        return self.kind in {"degenerate_face", "duplicate_face", "unreferenced_vertex"}


class MeshError(ValueError):
    """A mesh that the geometry cannot use. ``issues`` lists every problem found."""

    def __init__(self, message: str, issues=()):
        self.issues = [i if isinstance(i, MeshIssue) else MeshIssue(*i) for i in issues]
        hint = " (shapecorr_rs.repair_mesh can fix the degenerate/duplicate/unreferenced parts)"
        if any(i.repairable for i in self.issues) and not message.endswith(hint):
            message += hint  # once: a MeshError re-raised with the file's name keeps it
        super().__init__(message)

    @property
    def kind(self) -> str | None:
        """The kind of the first issue."""
        return self.issues[0].kind if self.issues else None

    @property
    def index(self) -> int | None:
        """The first offending vertex or face of the first issue."""
        return self.issues[0].index if self.issues else None


class MeshReadError(ValueError):
    """A mesh file that exists but cannot be read as a triangle mesh."""
