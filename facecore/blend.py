"""The slider's blend of a human's identity into an artistic face: the imprint (the default), the
paper's identity engineering, and the paper's two baselines.

**Imprint** (``"imprint"``, docs/method.md): the human's deformation from the average face is
applied on top of the artistic face's own gradients, F̃ = F_h^a · F_c, each triangle taking the
amount a = min(1, (1 − t) · g) with a gain g that is highest around the eyes, brows, nose and
mouth. The artistic face is never projected or replaced, so all of it, its residue outside the
human space included, is in every result; the inner face, where identity is read, takes the
human's shape first, the head's outline last. Measured against the other three modes at equal
style retention by two observers (docs/results.md).

**Identity engineering** (``"ie"``, the paper's Algorithm 1). Per space (log R, S, texture): project both faces, keep the artistic face's residue, score the
human's coefficients by V²/v normalised to [0, 1] per space, and take coefficient i from the
human where its score exceeds the threshold t. Because x_c = μ + φ V_c + r_c, the result is

    x̃(t) = x_c + Σ_{i : s_i > t} (V_h,i − V_c,i) φ_i,

so it depends on t only through how many coefficients, in descending score order, are taken.
``IdentityBlend`` keeps the current vectors and, on a new t, adds or removes only the components
whose selection changed, starting from the nearest of a few precomputed checkpoints when that is
closer: a slider drag touches one or two components, a jump at most a handful.

For the texture the kept vector is the identity change itself, already integrated (each
component's Poisson solution is precomputed in the model), at the working resolution; it is
added to the artistic face's full-resolution S and V with the hue held fixed.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError
from .gradients import GeometryFeatures
from .imprint import Imprint, imprint_texture_change
from .meshio import Face
from .model import GEOMETRY_SPACES, FaceModel
from .prepare import blend_input
from .reference import require_reference_topology
from .registration import Registration, canonical_face
from .rotations import compose_gradients
from .spaces import add_components
from .style import as_style
from .texture import FaceTexture, FixedHueSynthesis, blend_hue, hue_coefficients
from .uvlayout import reference_layout_texture

MODES = ("imprint", "ie", "linear", "transfer")
DEFAULT_MODE = "imprint"
MODE_LABELS = {
    "imprint": "imprint",
    "ie": "identity engineering",
    "linear": "linear interpolation",
    "transfer": "deformation transfer",
}
CROWD_MODES = ("imprint", "ie")
"""The modes a crowd is made in (``facecore.crowd``): the baselines are for comparison."""
CHECKPOINT_SPACING = 12
STAGES = ("selection", "pca", "rotations", "rhs", "solve", "texture")
TEXTURE_SPACE = "tex"


def check_unit(value, name: str) -> float:
    """Validate a number in [0, 1], naming it in the error."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number in [0, 1], got {value!r}") from None
    if not 0.0 <= number <= 1.0:
        raise ParameterError(f"{name} must be in [0, 1], got {number:g}")
    return number


def check_threshold(t) -> float:
    """Validate a slider threshold in [0, 1]."""
    return check_unit(t, "threshold")


def check_amount(w) -> float:
    """Validate a human-hue amount in [0, 1]."""
    return check_unit(w, "human-hue amount")


def normalised_scores(coefficients: np.ndarray, eigenvalues: np.ndarray) -> np.ndarray:
    """Per-coefficient PPCA scores V²/v divided by their maximum (all zero if the maximum is 0)."""
    scores = coefficients**2 / eigenvalues
    top = scores.max(initial=0.0)
    return scores / top if top > 0 else np.zeros_like(scores)


@dataclass(frozen=True)
class Selection:
    """How many coefficients of each space the result takes from the human."""

    transferred: dict[str, int]
    total: dict[str, int]


class IdentityBlend:
    """The result face as a function of the slider threshold t, for one human and one artistic face.

    Parameters
    ----------
    model : FaceModel
    human, artistic : Face or Registration
        Faces in the reference topology (each with an image texture, vertex colours or neither),
        or registrations of meshes of any topology. For a registered artistic mesh the result
        can be had on the artist's own mesh (``at(t, own_mesh=True)``, the default then).
    mode : {"imprint", "ie", "linear", "transfer"}
        The imprint (the default), the paper's identity engineering, or its baselines: linear interpolation of the
        full feature vectors with α = 1 − t, and deformation transfer F̃ = F_h^(1−t) · F_c (the
        human's gradient scaled in log R and S by 1 − t, so t = 0 is plain transfer; its texture
        adds (1 − t) of the human's tone change from the average).
    human_hue : float
        Amount w in [0, 1] by which the hue moves toward the human's (by w², the shorter way).

    Attributes
    ----------
    spaces : tuple of str
        The spaces in play: ``("logR", "S")``, plus ``"tex"`` when both faces have a colour and the
        model a texture space. Without it the result keeps the artistic face's colour.
    timings : dict of str to float
        Seconds spent in each stage (``STAGES``) by the last update.
    """

    def __init__(
        self,
        model: FaceModel,
        human,
        artistic,
        *,
        mode: str = DEFAULT_MODE,
        human_hue: float = 0.0,
        human_tone: np.ndarray | None = None,
    ):
        if mode not in MODES:
            raise ParameterError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        style = as_style(model, artistic)
        human = blend_input(human)
        if isinstance(human, Registration):
            human = human.face
        require_reference_topology(human)
        human = canonical_face(human, model.reference)
        self.model, self.style, self.human, self.mode = model, style, human, mode
        self.artistic, self.own_mesh, self.centroid = style.face, style.own_mesh, style.centroid
        self.artistic_features = style.features
        self.timings = dict.fromkeys(STAGES, 0.0)
        self._gradients = np.empty((model.reference.n_faces, 3, 3))
        self._prepare_texture(check_amount(human_hue), human_tone)
        self.spaces = GEOMETRY_SPACES + (
            (TEXTURE_SPACE,) if self.artistic_texture and self.human_texture else ()
        )
        if mode == "ie":
            self._prepare_identity_engineering()
        else:
            if mode == "imprint":
                self._imprint = Imprint(model, human.vertices, style.imprint)
            if TEXTURE_SPACE in self.spaces:
                self._prepare_baseline_texture()

    @functools.cached_property
    def human_features(self) -> GeometryFeatures:
        """The human's geometry features (the baselines blend them)."""
        return self.model.features(self.human.vertices)

    def _prepare_texture(self, human_hue: float, human_tone: np.ndarray | None) -> None:
        space = self.model.texture
        self.artistic_texture = self.human_texture = None
        self.texture_image = None
        if space is None or self.style.texture is None:
            return
        if human_tone is not None:
            human_texture = FaceTexture(None, None, None, np.asarray(human_tone, np.float64))
        else:
            human = reference_layout_texture(self.human, self.model.reference)
            if human is None:
                return
            human_texture = space.split(human)
        self.artistic_texture: FaceTexture = self.style.texture
        self.human_texture: FaceTexture = human_texture
        self._delta = np.zeros((2, space.resolution, space.resolution), np.float32)
        self.texture_image = np.empty(self.artistic_texture.saturation.shape + (3,), np.uint8)
        self.set_human_hue(human_hue)

    def set_human_hue(self, amount: float) -> None:
        """Set how far the hue moves toward the human's (0 keeps the artistic hue)."""
        amount = check_amount(amount)
        if self.artistic_texture is None:
            self.human_hue = amount
            return
        if amount > 0 and self.human_texture.hue is None:
            raise ParameterError("a human given by its tone alone has no hue to move toward")
        self.human_hue = amount
        style = self.style
        artistic = self.artistic_texture
        hue = artistic.hue if amount == 0 else blend_hue(artistic.hue, self.human_texture.hue, amount)
        self._synthesis = FixedHueSynthesis(
            artistic.saturation, artistic.value, hue, self.model.texture.work_map
        )
        own = self.own_mesh.texture if self.own_mesh is not None else None
        if own is not None:
            self._own_coefficients = style.own_hue_coefficients
            if amount > 0:
                human_at_own = self.human_texture.hue.reshape(-1)[self._own_reference_texels()]
                own_hue = own.hue.copy()
                own_hue[own.texels] = blend_hue(own.hue[own.texels], human_at_own, amount)
                self._own_coefficients = hue_coefficients(own_hue)

    def _prepare_identity_engineering(self) -> None:
        repaired = self.model.identity_features(self.human.vertices)
        self.coefficients = {}
        self._bases, base = {}, {}
        scores, deltas, spaces, rows = [], [], [], []
        for index, name in enumerate(self.spaces):
            if name == TEXTURE_SPACE:
                space = self.model.texture
                human = space.project(self.human_texture.tone)
                artistic = self.style.coefficients[name]
                self._bases[name] = space.images.reshape(space.n_components, -1)
                base[name] = np.zeros(self._bases[name].shape[1])
            else:
                space = self.model.spaces[name]
                human = space.project(repaired.space(name))
                artistic = self.style.coefficients[name]
                self._bases[name] = space.basis
                base[name] = self.artistic_features.space(name).copy()
            self.coefficients[name] = (human, artistic)
            scores.append(normalised_scores(human, space.eigenvalues))
            deltas.append(human - artistic)
            spaces.append(np.full(space.n_components, index))
            rows.append(np.arange(space.n_components))
        scores = np.concatenate(scores)
        order = np.argsort(-scores, kind="stable")
        self.scores = scores
        self._negated_scores = -scores[order]
        self._order_space = np.concatenate(spaces)[order]
        self._order_row = np.concatenate(rows)[order]
        self._order_delta = np.concatenate(deltas)[order]
        self._checkpoints = {0: {name: v.copy() for name, v in base.items()}}
        for start in range(0, len(order), CHECKPOINT_SPACING):
            stop = min(start + CHECKPOINT_SPACING, len(order))
            self._apply(base, start, stop, +1.0)
            self._checkpoints[stop] = {name: v.copy() for name, v in base.items()}
        self._current = {name: v.copy() for name, v in self._checkpoints[0].items()}
        self._taken = 0

    def _prepare_baseline_texture(self) -> None:
        space = self.model.texture
        if self.mode == "imprint":
            self._baseline_change = imprint_texture_change(space, self.human_texture.tone)
            return
        reference = self.artistic_texture.tone if self.mode == "linear" else space.average
        self._baseline_change = space.integrate(self.human_texture.tone - reference)

    def _apply(self, vectors, start: int, stop: int, sign: float) -> None:
        """Add (sign +1) or remove (−1) the components ranked [start, stop) to ``vectors``."""
        if stop <= start:
            return
        ranks = slice(start, stop)
        for index, name in enumerate(self.spaces):
            mine = self._order_space[ranks] == index
            if mine.any():
                add_components(
                    vectors[name],
                    self._bases[name],
                    self._order_row[ranks][mine],
                    sign * self._order_delta[ranks][mine],
                )

    def taken_count(self, t: float) -> int:
        """Number of coefficients (all spaces) with score > t."""
        return int(np.searchsorted(self._negated_scores, -check_threshold(t), side="left"))

    def selection(self, t: float) -> Selection:
        """Transferred coefficients per space at threshold t (identity-engineering mode)."""
        total = {
            name: (self.model.texture if name == TEXTURE_SPACE else self.model.spaces[name]).n_components
            for name in self.spaces
        }
        if self.mode != "ie":
            return Selection(dict.fromkeys(self.spaces, 0), total)
        taken = self._order_space[: self.taken_count(t)]
        return Selection({name: int((taken == i).sum()) for i, name in enumerate(self.spaces)}, total)

    def describe(self, t: float) -> str:
        """How much of the human the result takes at t, in words (for a status line)."""
        t = check_threshold(t)
        if self.mode == "ie":
            selection = self.selection(t)
            return "transferred: " + ", ".join(
                f"{name} {count}/{selection.total[name]}" for name, count in selection.transferred.items()
            )
        if self.mode == "imprint":
            gains = self.style.imprint.gains
            inner, outline = min(1.0, (1.0 - t) * gains.max()), (1.0 - t) * gains.min()
            return f"human's change taken: inner face {100 * inner:.0f} %, outline {100 * outline:.0f} %"
        return f"{MODE_LABELS[self.mode]}: {100 * (1.0 - t):.0f} % of the way to the human"

    def _advance(self, t: float) -> None:
        """Bring the kept vectors to threshold t (identity-engineering mode)."""
        started = time.perf_counter()
        target = int(np.searchsorted(self._negated_scores, -t, side="left"))
        nearest = min(CHECKPOINT_SPACING * round(target / CHECKPOINT_SPACING), len(self._negated_scores))
        if abs(nearest - target) < abs(self._taken - target):
            for name, vector in self._checkpoints[nearest].items():
                self._current[name][:] = vector
            self._taken = nearest
        picked = time.perf_counter()
        if target > self._taken:
            self._apply(self._current, self._taken, target, +1.0)
        else:
            self._apply(self._current, target, self._taken, -1.0)
        self._taken = target
        self.timings["selection"] = picked - started
        self.timings["pca"] = time.perf_counter() - picked

    def _geometry(self, vectors) -> GeometryFeatures:
        n = self.model.reference.n_faces
        return GeometryFeatures(vectors["logR"].reshape(n, 3), vectors["S"].reshape(n, 6))

    def full_vectors(self, t: float) -> dict[str, np.ndarray]:
        """Every space's vector at t recomputed from scratch (identity-engineering mode; for checks)."""
        vectors = {name: vector.copy() for name, vector in self._checkpoints[0].items()}
        self._apply(vectors, 0, self.taken_count(t), +1.0)
        return vectors

    def full_features(self, t: float) -> GeometryFeatures:
        """The identity-engineering geometry features at t, recomputed from scratch (for checks)."""
        return self._geometry(self.full_vectors(t))

    def features_at(self, t: float) -> GeometryFeatures:
        """The blended geometry features at t (identity-engineering mode), updated incrementally."""
        self._advance(check_threshold(t))
        return self._geometry(self._current)

    def texture_change_at(self, t: float) -> np.ndarray | None:
        """The identity change of S and V at t, (2, M) float64 at the working resolution's texels."""
        if TEXTURE_SPACE not in self.spaces:
            return None
        t = check_threshold(t)
        if self.mode == "ie":
            self._advance(t)
            return self._current[TEXTURE_SPACE].reshape(2, -1)
        return (1.0 - t) * self._baseline_change

    def _baseline_gradients(self, t: float) -> np.ndarray:
        human, artistic = self.human_features, self.artistic_features
        if self.mode == "linear":
            features = GeometryFeatures(
                t * artistic.log_rotation + (1 - t) * human.log_rotation,
                t * artistic.stretch + (1 - t) * human.stretch,
            )
            return features.gradients()
        identity = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
        scaled = GeometryFeatures(
            (1 - t) * human.log_rotation, identity + (1 - t) * (human.stretch - identity)
        )
        return scaled.gradients() @ artistic.gradients()

    def vertices_at(self, t: float) -> np.ndarray:
        """Result vertex positions (9409, 3) float64 at threshold t."""
        t = check_threshold(t)
        if self.mode == "ie":
            features = self.features_at(t)
            started = time.perf_counter()
            gradients = compose_gradients(features.log_rotation, features.stretch, self._gradients)
        elif self.mode == "imprint":
            self.timings["selection"] = self.timings["pca"] = 0.0
            started = time.perf_counter()
            gradients = self._imprint.gradients(t, self._gradients)
        else:
            self.timings["selection"] = self.timings["pca"] = 0.0
            started = time.perf_counter()
            gradients = self._baseline_gradients(t)
        composed = time.perf_counter()
        rhs = self.model.solver.right_hand_side(gradients)
        assembled = time.perf_counter()
        vertices = self.model.solver.back_substitute(rhs, self.centroid)
        self.timings["rotations"] = composed - started
        self.timings["rhs"] = assembled - composed
        self.timings["solve"] = time.perf_counter() - assembled
        return vertices

    def _scatter_change(self, change: np.ndarray) -> None:
        """Write the masked change (2, M) into the working-resolution images (zero outside the mask)."""
        self._delta.reshape(2, -1)[:, self.model.texture.work_map.texels] = change

    def texture_at(self, t: float) -> np.ndarray | None:
        """Result texture (1024, 1024, 3) uint8 at threshold t, or the artistic face's colour as it is.

        Returns an internal buffer that the next call overwrites; copy it to keep it.
        """
        change = self.texture_change_at(t)
        if change is None:
            self.timings["texture"] = 0.0
            return self.artistic.texture
        started = time.perf_counter()
        self._synthesis(change, self.texture_image)
        self.timings["texture"] = time.perf_counter() - started
        return self.texture_image

    def _own_reference_texels(self) -> np.ndarray:
        """For each reached own texel, the full-resolution reference texel it reads (for the hue)."""
        from .uvlayout import TEXTURE_SIZE

        own = self.own_mesh.texture
        work = self.model.texture.resolution
        index = own.indices[:, 0]
        rows, cols = np.divmod(index, work)
        scale = TEXTURE_SIZE // work
        return rows * scale * TEXTURE_SIZE + cols * scale

    def own_texture_at(self, t: float) -> np.ndarray | None:
        """The artist's own texture at t (its own size and layout), or as it is without a texture space."""
        source = self.own_mesh.mesh
        change = self.texture_change_at(t)
        if change is None or self.own_mesh.texture is None:
            return source.texture
        self._scatter_change(change)
        started = time.perf_counter()
        out = self.own_mesh.texture_image(self._delta[0], self._delta[1], self._own_coefficients)
        self.timings["texture"] = time.perf_counter() - started
        return out

    def own_vertices_at(self, t: float) -> np.ndarray:
        """The artist's own mesh's vertices (n_artist, 3) at t (needs a registered artistic mesh)."""
        if self.own_mesh is None:
            raise ParameterError("the artistic face has no mesh of its own (it is in the reference topology)")
        vertices = self.vertices_at(t)
        started = time.perf_counter()
        moved = self.own_mesh.vertices(vertices - self.artistic.vertices)
        self.timings["own_mesh"] = time.perf_counter() - started
        return moved

    def in_canonical_frame(self, result: Face) -> Face:
        """A result of :meth:`at` in the canonical frame (centimetres, Y up) every viewport and
        export in metres shares: on the artist's own mesh it comes in the artist's units and frame."""
        if self.own_mesh is None:
            return result
        return result.with_vertices(self.own_mesh.frame.to_canonical(result.vertices))

    def at(self, t: float, own_mesh: bool | None = None) -> Face:
        """The result face at threshold t ∈ [0, 1]: t = 1 is the artistic face, t = 0 the most identity.

        Parameters
        ----------
        t : float
        own_mesh : bool, optional
            Return the result on the artist's own mesh (its topology, UVs, texture and parts);
            the default when the artistic face was given as a registration of its own mesh.
        """
        if own_mesh is None:
            own_mesh = self.own_mesh is not None
        if own_mesh:
            if self.own_mesh is None:
                raise ParameterError(
                    "the artistic face has no mesh of its own (it is in the reference topology)"
                )
            source = self.own_mesh.mesh
            return Face(
                self.own_vertices_at(t),
                source.faces,
                source.uv,
                self.own_texture_at(t),
                source.vertex_colors,
                name=f"{self.human.name} into {source.name} at t={t:g}",
                normals=source.normals,
            )
        vertices = self.vertices_at(t)
        texture = self.texture_at(t)
        name = f"{self.human.name} into {self.artistic.name} at t={t:g}"
        if TEXTURE_SPACE in self.spaces:
            return Face(
                vertices, self.model.reference.faces, self.model.reference.uv, texture.copy(), name=name
            )
        uv = self.artistic.uv if self.artistic.uv is not None else self.model.reference.uv
        return Face(vertices, self.model.reference.faces, uv, texture, self.artistic.vertex_colors, name=name)
