"""The artistic face prepared once, for as many blends as are made into it.

A ``Style`` holds what every blend into one artistic face shares: the face in the reference
topology and the canonical frame, its geometry features, the transfer back onto the artist's own
mesh, its texture split into tone and hue, and each mode's projections of it. The window keeps one
while only the human changes; a crowd makes every character from one.
"""

from __future__ import annotations

import functools

import numpy as np

from .errors import ParameterError
from .gradients import GeometryFeatures
from .imprint import ImprintStyle
from .meshio import Face
from .model import GEOMETRY_SPACES, FaceModel
from .ownmesh import OwnMeshTransfer
from .prepare import PreparedFace, blend_input
from .reference import require_reference_topology
from .registration import Registration, canonical_face
from .texture import FaceTexture, hue_coefficients
from .uvlayout import reference_layout_texture


class Style:
    """An artistic face ready to take humans.

    Parameters
    ----------
    model : FaceModel
    artistic : PreparedFace, Registration or Face
        In the reference topology, or registered to it; a mesh of its own topology gives results
        on that mesh (``own_mesh``).

    Attributes
    ----------
    face : Face
        The artistic face in the reference topology and the canonical frame.
    own_mesh : OwnMeshTransfer or None
        The transfer of results onto the artist's own mesh, when it came with one.
    centroid : (3,) float64
        Where the results' vertices are centred.
    features : GeometryFeatures
    texture : FaceTexture or None
        Its colour split into tone and hue in the reference layout (None without a colour or a
        texture space).
    own_hue_coefficients : (H, W, 3) float32 or None
        The hue of its own texture, ready for synthesis (the reference layout's synthesis takes
        the hue as it is).
    """

    def __init__(self, model: FaceModel, artistic):
        artistic = blend_input(artistic)
        self.model = model
        self.own_mesh = None
        if isinstance(artistic, Registration):
            if artistic.source is not artistic.face:
                work = model.texture.resolution if model.texture is not None else None
                self.own_mesh = OwnMeshTransfer.prepare(artistic.source, artistic.face, work, artistic.frame)
            artistic = artistic.face
        require_reference_topology(artistic)
        self.face: Face = canonical_face(artistic, model.reference)
        self.centroid = self.face.vertices.mean(axis=0)
        self.features: GeometryFeatures = model.features(self.face.vertices)
        self.texture: FaceTexture | None = None
        self.own_hue_coefficients = None
        layout = reference_layout_texture(self.face, model.reference) if model.texture is not None else None
        if layout is not None:
            self.texture = model.texture.split(layout)
            if self.own_mesh is not None and self.own_mesh.texture is not None:
                self.own_hue_coefficients = hue_coefficients(self.own_mesh.texture.hue)

    @property
    def name(self) -> str:
        """The artistic face's name (its own mesh's, when it has one)."""
        return (self.own_mesh.mesh if self.own_mesh is not None else self.face).name

    @functools.cached_property
    def imprint(self) -> ImprintStyle:
        """What the imprint needs of this face (made on first use)."""
        return ImprintStyle(self.model, self.features)

    @functools.cached_property
    def coefficients(self) -> dict[str, np.ndarray]:
        """The face's coefficients in each geometry space, and in the texture space (``"tex"``)
        when it has a colour: what identity engineering swaps (made on first use)."""
        spaces = self.model.spaces
        out = {name: spaces[name].project(self.features.space(name)) for name in GEOMETRY_SPACES}
        if self.texture is not None:
            out["tex"] = self.model.texture.project(self.texture.tone)
        return out

    def prepare_for(self, mode: str) -> Style:
        """Make now what ``mode`` reads (before worker processes fork, so each does not make it)."""
        if mode == "imprint":
            _ = self.imprint
        elif mode == "ie":
            _ = self.coefficients
        elif mode not in ("linear", "transfer"):
            raise ParameterError(f"no mode {mode!r}")
        return self


def as_style(model: FaceModel, artistic) -> Style:
    """``artistic`` if it is a Style of ``model``, else a new Style of it."""
    if isinstance(artistic, Style):
        if artistic.model is not model:
            raise ParameterError("the style was prepared with another face model")
        return artistic
    if not isinstance(artistic, (PreparedFace, Registration, Face)):
        raise ParameterError(
            f"an artistic face must be a Face, Registration or Style, got {type(artistic).__name__}"
        )
    return Style(model, artistic)
