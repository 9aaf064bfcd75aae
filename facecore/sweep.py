"""The sweep: every method over held-out humans × artistic faces × thresholds t, measured and judged.

``evaluate`` blends every human into every style with every method (``MODES``) at every t and
measures each result. **Style retention** is the result's distance from the artistic face
(geometry: mean vertex distance over the bounding-box diagonal, ``geometry_distance``; texture:
mean CIEDE2000 ΔE over the face-area texels at the model's working texture resolution,
``texture_delta_e``). **Identity** is the recognition rate of the observers (``observer``) in the
paper's three-alternative questionnaire. An ``Evaluation`` holds every number of a run.

Methods are compared at equal style retention (``equal_retention``), not at equal t: the same t
means different things to different methods.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .blend import MODES, IdentityBlend, check_threshold
from .dataset import HELD_OUT_SEED_BASE, held_out_human
from .errors import ParameterError
from .meshio import Face
from .observer import (
    CANDIDATES,
    DEFAULT_QUESTIONNAIRES,
    ProportionObserver,
    check_humans,
    check_questionnaires,
    descriptor_distance,
    network_recognition_rates,
    proportions,
    recognition_rates,
    style_recognition_rates,
)
from .registration import Registration

DEFAULT_THRESHOLDS = (0.0, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0)
DEFAULT_HUMANS = 30
DEFAULT_TEXTURE_HUMANS = 3
EQUAL_RETENTION_LEVELS = 5
NETWORK_FACE_UNITS = 1.5
"""Progress units (geometry blends of one human and style over the sweep) per face the network
observer describes: a sweep of 15 thresholds blends in about 0.07 s, a face is described in about 0.1 s."""

Progress = Callable[[float, str], None]


def geometry_distance(vertices: np.ndarray, artistic: np.ndarray) -> np.ndarray:
    """Mean vertex distance of results from the artistic face over its bounding-box diagonal.

    Parameters
    ----------
    vertices : (..., n, 3) float64
    artistic : (n, 3) float64

    Returns
    -------
    distance : (...) float64
    """
    diagonal = np.linalg.norm(artistic.max(axis=0) - artistic.min(axis=0))
    return np.linalg.norm(np.asarray(vertices) - artistic, axis=-1).mean(axis=-1) / diagonal


def texture_lab(texture: np.ndarray, work_map) -> np.ndarray:
    """CIELAB (M, 3) float64 of an sRGB texture in the reference layout at a working layout's texels.

    Parameters
    ----------
    texture : (F, F, 3) uint8
        F a multiple of ``work_map.size``; block-averaged (in sRGB) to the working resolution.
    work_map : TexelMap
    """
    from skimage.color import rgb2lab

    size = work_map.size
    factor = texture.shape[0] // size
    # Integer block sums, rows then columns: exact, and several times faster than a float mean
    # over the two strided axes at once.
    rows = np.asarray(texture[..., :3]).reshape(size, factor, -1).sum(axis=1, dtype=np.uint32)
    sums = rows.reshape(size, size, factor, 3).sum(axis=2).reshape(-1, 3)[work_map.texels]
    return rgb2lab((sums / (255.0 * factor * factor))[None])[0]


def texture_delta_e(lab: np.ndarray, artistic_lab: np.ndarray) -> float:
    """Mean CIEDE2000 ΔE between two (M, 3) CIELAB texel sets."""
    from skimage.color import deltaE_ciede2000

    return float(deltaE_ciede2000(lab, artistic_lab).mean())


def check_counts(humans: int, textured: int = 0, questionnaires: int = 1) -> None:
    """Validate the sizes of an evaluation: at least 3 humans, 0 to all of them textured, a questionnaire."""
    check_humans(humans)
    if not 0 <= textured <= humans:
        raise ParameterError(
            f"the number of textured humans must be between 0 and the number of humans "
            f"({humans}), got {textured}"
        )
    check_questionnaires(questionnaires)


def held_out_humans(model, count: int, textured: int = 0) -> list[Face]:
    """The first ``count`` held-out humans (seeds the model never uses) as reference-topology faces.

    The first ``textured`` of them get their generated skin (``skin.skin_texture`` with the
    held-out texture seeds, as the demo human), generated at the model's working texture
    resolution (all the texture space reads of a human) and upsampled bilinearly to 1024²;
    with a model without a texture space none has one.
    """
    from .skin import skin_texture, texture_seed
    from .uvlayout import TEXTURE_SIZE, resize_texture

    check_counts(count, textured)
    reference = model.reference
    faces = []
    for index in range(count):
        vertices = held_out_human(reference, index)
        texture = None
        if index < textured and model.texture is not None:
            seed = texture_seed(index, HELD_OUT_SEED_BASE)
            texture, _ = skin_texture(vertices, reference.landmarks, model.texture.work_map, seed)
            # Upsampled once here rather than by every blend that reads it.
            texture = resize_texture(texture, TEXTURE_SIZE)
        faces.append(Face(vertices, reference.faces, reference.uv, texture, name=f"held-out {index}"))
    return faces


def check_thresholds(thresholds: Sequence[float]) -> np.ndarray:
    """Distinct thresholds in [0, 1], (T,) float64 ascending; at least two for a curve."""
    values = np.unique([check_threshold(t) for t in thresholds])
    if len(values) < 2:
        raise ParameterError(f"a sweep needs at least two different thresholds, got {len(values)}")
    return values


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Every measurement of one evaluation run.

    Attributes
    ----------
    methods : tuple of str
        ``MODES``, in the order of the arrays' first axis (M).
    thresholds : (T,) float64
        Ascending.
    styles, humans : tuple of str
        Names of the S artistic faces and H humans.
    geometry_distance : (M, S, H, T) float64
        ``geometry_distance`` of each result.
    texture_delta_e : (M, S, H, T) float64
        Mean ΔE of each result's texture from the artistic face's; NaN where not measured
        (a human or artistic face without colour).
    recognition, recognition_noiseless : (M, Q, S, T) float64
        Recognition rate of each questionnaire, per style, by the observer and by its noise-free
        version.
    observer : ProportionObserver
    questionnaires, seed : int
    seconds : float
        Wall-clock time of the measurement.
    texture_resolution : int or None
        Working resolution at which ΔE was computed.
    network_observer : dict or None
        The network observer's definition (``describe()``); None (and every ``network_`` field
        None) when the evaluation ran without one.
    network_humans : (H, D) float64
        Descriptors of the humans' grey renders.
    network_artistic : (S, D) float64
        Descriptors of the artistic faces' grey renders.
    network_results : (M, S, H, T, D) float64
        Descriptors of every result's grey render.
    network_distance : (M, S, H, T) float64
        The network's style distance: d(result, artistic face), Euclidean between descriptors.
    network_recognition : (M, Q, S, T) float64
        The network's recognition rate in each questionnaire (the same trials as ``recognition``).
    network_style_recognition : (M, S, T) float64 or None
        Fraction of each style's results (over the humans) that the network tells were made from
        that style, of all S (``observer.style_recognition_rates``); None with one style (trivial).
    network_textured_distance : (M, S, H, T) float64 or None
        d(result, artistic face) between textured renders; NaN where not measured (a human or
        artistic face without colour); None when the textured renders were not made.
    network_textured_recognition : (M, Q, S, T) float64 or None
        The network's recognition of textured renders among the textured humans only (their own
        seeded trials); NaN for styles without colour; None with fewer than 3 textured humans.
    """

    methods: tuple
    thresholds: np.ndarray
    styles: tuple
    humans: tuple
    geometry_distance: np.ndarray
    texture_delta_e: np.ndarray
    recognition: np.ndarray
    recognition_noiseless: np.ndarray
    observer: ProportionObserver
    questionnaires: int
    seed: int
    seconds: float
    texture_resolution: int | None
    network_observer: dict | None = None
    network_humans: np.ndarray | None = None
    network_artistic: np.ndarray | None = None
    network_results: np.ndarray | None = None
    network_distance: np.ndarray | None = None
    network_recognition: np.ndarray | None = None
    network_style_recognition: np.ndarray | None = None
    network_textured_distance: np.ndarray | None = None
    network_textured_recognition: np.ndarray | None = None

    @property
    def has_network(self) -> bool:
        """Whether the network observer judged this evaluation too."""
        return self.network_observer is not None

    def network_style_distance(self) -> np.ndarray:
        """Mean network distance (M, T) from the artistic faces over styles and humans."""
        return self._network("network_distance").mean(axis=(1, 2))

    def network_recognition_rate(self) -> np.ndarray:
        """The network's recognition rate (M, Q, T) of each questionnaire over all styles."""
        return self._network("network_recognition").mean(axis=2)

    def network_style_rate(self) -> np.ndarray | None:
        """The network's style K-AFC rate (M, T) over all styles and humans; None with one style."""
        self._network("network_distance")
        rates = self.network_style_recognition
        return None if rates is None else rates.mean(axis=1)

    def _network(self, name: str) -> np.ndarray:
        value = getattr(self, name)
        if value is None:
            raise ParameterError("this evaluation ran without the network observer")
        return value

    def style_distance(self) -> np.ndarray:
        """Mean geometry distance (M, T) over styles and humans."""
        return self.geometry_distance.mean(axis=(1, 2))

    def texture_difference(self) -> np.ndarray:
        """Mean ΔE (M, T) over the measured results (NaN if none was measured)."""
        measured = np.isfinite(self.texture_delta_e)
        total = np.where(measured, self.texture_delta_e, 0.0).sum(axis=(1, 2))
        count = measured.sum(axis=(1, 2))
        return np.divide(total, count, out=np.full(total.shape, np.nan), where=count > 0)

    def recognition_rate(self, noiseless: bool = False) -> np.ndarray:
        """Recognition rate (M, Q, T) of each questionnaire over all styles."""
        return (self.recognition_noiseless if noiseless else self.recognition).mean(axis=2)

    @property
    def textured_humans(self) -> int:
        """How many humans had their texture measured (in at least one style)."""
        return int(np.isfinite(self.texture_delta_e).any(axis=(0, 1, 3)).sum())


def _plain(face) -> Face:
    """The geometry of a face only: without colour the blend skips the texture space, whose
    construction (two 1024² HSV splits) would cost ten times the geometry's; the geometry result
    does not depend on it (scores are normalised per space)."""
    return Face(face.vertices, face.faces, face.uv, name=face.name)


def _unique_names(names: list[str]) -> tuple:
    """Names made distinct (the report keys styles by name) by numbering repeats."""
    seen: dict[str, int] = {}
    unique = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        unique.append(name if seen[name] == 1 else f"{name} ({seen[name]})")
    return tuple(unique)


def _has_colour(face) -> bool:
    return face.texture is not None or face.vertex_colors is not None


def evaluate(
    model,
    humans: Sequence[Face],
    artistic: Sequence,
    *,
    thresholds: Sequence[float] = DEFAULT_THRESHOLDS,
    questionnaires: int = DEFAULT_QUESTIONNAIRES,
    seed: int = 0,
    observer: ProportionObserver | None = None,
    network=None,
    progress: Progress | None = None,
) -> Evaluation:
    """Sweep every method over the thresholds for every human and artistic face, and judge it.

    Parameters
    ----------
    model : FaceModel
    humans : sequence of Face
        At least 3, in the reference topology. Those with a colour also have their texture's
        retention measured (the geometry and the identity are measured for all).
    artistic : sequence of Face or Registration
        The styles, in the reference topology or registered to it.
    thresholds : sequence of float
        At least two distinct values in [0, 1].
    questionnaires : int
    seed : int
        Of the questionnaires (the same for every method and threshold).
    observer : ProportionObserver, optional
        Default: ``ProportionObserver.of_population(model.reference)``.
    network : observer.Describer, optional
        A second, network observer (``embody.recognition.NetworkObserver``): an object whose
        ``descriptors(vertices (N, n, 3), textures=None)`` returns (N, D) descriptors and whose
        ``describe()`` returns its definition. Every result, human and artistic face is then
        described (grey; and textured for the humans and styles with a colour), and the
        ``network_`` fields are filled in (``observer`` module).
    progress : callable(fraction, message), optional

    Returns
    -------
    Evaluation
    """
    started = time.perf_counter()
    check_counts(len(humans), questionnaires=questionnaires)
    if not artistic:
        raise ParameterError("give at least one artistic face")
    thresholds = check_thresholds(thresholds)
    styles = [a.face if isinstance(a, Registration) else a for a in artistic]
    observer = observer if observer is not None else ProportionObserver.of_population(model.reference)
    report = progress or (lambda fraction, message: None)
    landmarks = model.reference.landmarks
    work_map = model.texture.work_map if model.texture is not None else None
    shape = (len(MODES), len(styles), len(humans), len(thresholds))
    distance = np.empty(shape)
    delta_e = np.full(shape, np.nan)
    marks = np.empty(shape + (len(landmarks), 3))
    # Descending t lets identity engineering add components incrementally, as a slider does.
    order = np.argsort(-thresholds)
    textured = [_has_colour(h) for h in humans]
    # A textured blend costs about ten geometry blends (its construction splits two 1024² textures).
    units = len(styles) * len(humans) * len(MODES) * (1 + 10 * np.mean(textured))
    seen = None
    if network is not None:
        seen = _NetworkSweep(network, model.reference, humans, styles, shape, textures=work_map is not None)
    if seen is not None:
        # Each face the network is shown (render, chip, ResNet) costs about 1.5 geometry blends.
        units += (
            NETWORK_FACE_UNITS * len(MODES) * len(styles) * len(thresholds) * (len(humans) + sum(textured))
        )
        report(0.0, "the network observer: humans and artistic faces")
        seen.describe_inputs()
    done = 0.0
    for s, style in enumerate(styles):
        style_plain = _plain(style)
        style_lab = None
        if work_map is not None and _has_colour(style):
            style_lab = texture_lab(
                seen.style_textures[s] if seen is not None else _reference_texture(style, model), work_map
            )
        for h, human in enumerate(humans):
            report(done / units, f"{style.name or f'style {s + 1}'}, human {h + 1}/{len(humans)}")
            for m, mode in enumerate(MODES):
                blend = IdentityBlend(model, _plain(human), style_plain, mode=mode)
                batch = np.empty((len(thresholds),) + style.vertices.shape) if seen is not None else None
                for k in order:
                    vertices = blend.vertices_at(thresholds[k])
                    marks[m, s, h, k] = vertices[landmarks]
                    distance[m, s, h, k] = geometry_distance(vertices, style.vertices)
                    if batch is not None:
                        batch[k] = vertices
                done += 1
                if seen is not None:
                    seen.describe_results(m, s, h, batch)
                    done += NETWORK_FACE_UNITS * len(thresholds)
                if style_lab is not None and textured[h]:
                    blend = IdentityBlend(model, human, style, mode=mode)
                    for k in order:
                        texture = blend.texture_at(thresholds[k])
                        delta_e[m, s, h, k] = texture_delta_e(texture_lab(texture, work_map), style_lab)
                        if seen is not None and seen.textured_style(s):
                            # The textured blend's geometry is the plain one's (tested).
                            seen.describe_textured_result(m, s, h, k, batch[k], texture)
                    done += 10
                    if seen is not None and seen.textured_style(s):
                        done += NETWORK_FACE_UNITS * len(thresholds)
    report(1.0, "questionnaires")
    human_features = proportions(np.stack([h.vertices[landmarks] for h in humans]))
    features = proportions(marks)
    recognition = np.empty((len(MODES), questionnaires, len(styles), len(thresholds)))
    noiseless = np.empty_like(recognition)
    perfect = observer.without_noise()
    for m in range(len(MODES)):
        for k in range(len(thresholds)):
            results = features[m, :, :, k]
            recognition[m, :, :, k] = recognition_rates(
                observer, human_features, results, questionnaires, seed
            )
            noiseless[m, :, :, k] = recognition_rates(perfect, human_features, results, questionnaires, seed)
    return Evaluation(
        methods=MODES,
        thresholds=thresholds,
        styles=_unique_names([style.name or f"style {s + 1}" for s, style in enumerate(styles)]),
        humans=tuple(h.name or f"human {i + 1}" for i, h in enumerate(humans)),
        geometry_distance=distance,
        texture_delta_e=delta_e,
        recognition=recognition,
        recognition_noiseless=noiseless,
        observer=observer,
        questionnaires=questionnaires,
        seed=seed,
        seconds=time.perf_counter() - started,
        texture_resolution=None if work_map is None else work_map.size,
        **(seen.judge(questionnaires, seed) if seen is not None else {}),
    )


def _reference_texture(face, model):
    from .uvlayout import reference_layout_texture

    return reference_layout_texture(face, model.reference)


class _NetworkSweep:
    """The network observer's part of a sweep: the descriptors it collects, and its answers."""

    def __init__(self, network, reference, humans, styles, shape, textures: bool):
        from .uvlayout import reference_layout_texture

        self.network = network
        # Textured results are made with a model that has a texture space, for a human and a style with a colour.
        self.textures = textures and any(map(_has_colour, humans)) and any(map(_has_colour, styles))
        self.humans, self.styles = humans, styles
        self.shape = shape
        self.style_textures = [
            reference_layout_texture(style, reference) if _has_colour(style) else None for style in styles
        ]
        self.human_textures = [
            reference_layout_texture(human, reference) if _has_colour(human) else None for human in humans
        ]
        self.results = None
        self.textured_results = None

    def describe_inputs(self) -> None:
        self.human_descriptors = self.network.descriptors(np.stack([h.vertices for h in self.humans]))
        self.artistic_descriptors = self.network.descriptors(np.stack([s.vertices for s in self.styles]))
        size = self.human_descriptors.shape[1]
        self.results = np.empty(self.shape + (size,))
        self.textured_humans = np.full((len(self.humans), size), np.nan)
        self.textured_artistic = np.full((len(self.styles), size), np.nan)
        for index, texture in enumerate(self.human_textures if self.textures else ()):
            if texture is not None:
                self.textured_humans[index] = self.network.descriptors(
                    self.humans[index].vertices[None], [texture]
                )[0]
        for index, texture in enumerate(self.style_textures if self.textures else ()):
            if texture is not None:
                self.textured_artistic[index] = self.network.descriptors(
                    self.styles[index].vertices[None], [texture]
                )[0]
        if self.textures:
            self.textured_results = np.full(self.results.shape, np.nan)

    def textured_style(self, s: int) -> bool:
        return self.textured_results is not None and self.style_textures[s] is not None

    def describe_results(self, m: int, s: int, h: int, vertices: np.ndarray) -> None:
        self.results[m, s, h] = self.network.descriptors(vertices)

    def describe_textured_result(self, m: int, s: int, h: int, k: int, vertices: np.ndarray, texture) -> None:
        self.textured_results[m, s, h, k] = self.network.descriptors(vertices[None], [texture])[0]

    def judge(self, questionnaires: int, seed: int) -> dict:
        """The ``network_`` fields of the Evaluation."""
        methods, styles, _, steps = self.shape
        recognition = np.empty((methods, questionnaires, styles, steps))
        for m in range(methods):
            for k in range(steps):
                recognition[m, :, :, k] = network_recognition_rates(
                    self.human_descriptors, self.results[m, :, :, k], questionnaires, seed
                )
        fields = {
            "network_observer": self.network.describe() if hasattr(self.network, "describe") else {},
            "network_humans": self.human_descriptors,
            "network_artistic": self.artistic_descriptors,
            "network_results": self.results,
            "network_distance": descriptor_distance(
                self.results, self.artistic_descriptors[None, :, None, None]
            ),
            "network_recognition": recognition,
            "network_style_recognition": (
                style_recognition_rates(self.results, self.artistic_descriptors, seed) if styles > 1 else None
            ),
        }
        if self.textured_results is not None:
            fields["network_textured_distance"] = descriptor_distance(
                self.textured_results, self.textured_artistic[None, :, None, None]
            )
            humans = np.flatnonzero(np.isfinite(self.textured_humans).all(axis=1))
            coloured = np.flatnonzero(np.isfinite(self.textured_artistic).all(axis=1))
            if len(humans) >= CANDIDATES and len(coloured):
                rates = np.full((methods, questionnaires, styles, steps), np.nan)
                for m in range(methods):
                    for k in range(steps):
                        results = self.textured_results[m][np.ix_(coloured, humans)][:, :, k]
                        rates[m][:, coloured, k] = network_recognition_rates(
                            self.textured_humans[humans], results, questionnaires, seed
                        )
                fields["network_textured_recognition"] = rates
        return fields


STYLE_MEASURES = ("geometry", "network")
"""What ``equal_retention`` can hold equal: the geometric distance from the artistic face, or the
network's descriptor distance from it."""


@dataclass(frozen=True, eq=False)
class EqualRetention:
    """Each method's recognition interpolated at common levels of one style-retention measure.

    Attributes
    ----------
    measure : str
        ``"geometry"`` (mean geometry distance from the artistic face) or ``"network"`` (mean
        network descriptor distance from it).
    levels : (L,) float64
        Mean distances in that measure, within the range every method reaches.
    thresholds : (M, L) float64
        The t at which each method reaches each level (interpolated).
    texture_delta_e : (M, L) float64
        Its mean texture ΔE there (NaN when not measured).
    recognition, recognition_noiseless : (M, Q, L) float64
        Each questionnaire's recognition rate there, interpolated along that questionnaire's curve.
    monotone : (M,) bool
        Whether the method's mean distance falls strictly as t rises (else the curve is taken
        in order of distance).
    geometry_distance : (M, L) float64
        The mean geometry distance there (the levels themselves for the geometric measure).
    network_distance : (M, L) float64 or None
        The mean network distance there; None without the network observer.
    network_recognition : (M, Q, L) float64 or None
        The network's recognition rate there, per questionnaire; None without it.
    """

    levels: np.ndarray
    thresholds: np.ndarray
    texture_delta_e: np.ndarray
    recognition: np.ndarray
    recognition_noiseless: np.ndarray
    monotone: np.ndarray
    measure: str = "geometry"
    geometry_distance: np.ndarray | None = None
    network_distance: np.ndarray | None = None
    network_recognition: np.ndarray | None = None


def equal_retention(
    evaluation: Evaluation, levels: Sequence[float] | None = None, measure: str = "geometry"
) -> EqualRetention:
    """Interpolate every method's curve at common style-retention levels.

    Parameters
    ----------
    evaluation : Evaluation
    levels : sequence of float, optional
        Mean distances in the measure; default ``EQUAL_RETENTION_LEVELS`` evenly spaced up to
        the largest distance that every method reaches (0, where every method gives the
        artistic face, is left out).
    measure : str
        ``"geometry"`` (default) or ``"network"`` (needs an evaluation with the network observer).
    """
    if measure not in STYLE_MEASURES:
        raise ParameterError(f"the style measure must be one of {', '.join(STYLE_MEASURES)}, got {measure!r}")
    network = evaluation.has_network
    if measure == "network" and not network:
        raise ParameterError(
            "equal retention at network distance needs an evaluation with the network observer"
        )
    geometry = evaluation.style_distance()
    distance = geometry if measure == "geometry" else evaluation.network_style_distance()
    if levels is None:
        levels = (
            distance.max(axis=1).min() * np.arange(1, EQUAL_RETENTION_LEVELS + 1) / EQUAL_RETENTION_LEVELS
        )
    levels = np.asarray(levels, np.float64)
    curves = {
        "thresholds": evaluation.thresholds,
        "texture_delta_e": evaluation.texture_difference(),
        "geometry_distance": geometry,
    }
    rates = {
        "recognition": evaluation.recognition_rate(),
        "recognition_noiseless": evaluation.recognition_rate(noiseless=True),
    }
    if network:
        curves["network_distance"] = evaluation.network_style_distance()
        rates["network_recognition"] = evaluation.network_recognition_rate()
    methods = len(evaluation.methods)
    out = {name: np.empty((methods, len(levels))) for name in curves}
    out.update({name: np.empty((methods, evaluation.questionnaires, len(levels))) for name in rates})
    monotone = np.empty(methods, bool)
    for m in range(methods):
        order = np.lexsort((-evaluation.thresholds, distance[m]))
        x = distance[m, order]
        monotone[m] = bool(np.all(np.diff(distance[m]) < 0))
        for name, curve in curves.items():
            out[name][m] = np.interp(levels, x, (curve if curve.ndim == 1 else curve[m])[order])
        for name, source in rates.items():
            # Per questionnaire: the spread at a level is then the spread of real questionnaires.
            out[name][m] = np.stack(
                [np.interp(levels, x, questionnaire) for questionnaire in source[m][:, order]]
            )
    out[f"{measure}_distance"][:] = levels  # exactly, not through interpolation
    return EqualRetention(levels=levels, monotone=monotone, measure=measure, **out)
