import numpy as np
import pytest

from facecore.spaces import fit_pca


@pytest.fixture
def samples():
    rng = np.random.default_rng(3)
    latent = rng.standard_normal((40, 5)) * np.array([5, 4, 3, 2, 1.0])
    return latent @ rng.standard_normal((5, 300)) + rng.standard_normal(300)


@pytest.mark.parametrize("weighted", [False, True])
def test_basis_is_orthonormal_in_its_inner_product(samples, weighted):
    weights = np.linspace(0.5, 2.0, samples.shape[1]) if weighted else None
    space = fit_pca(samples, 5, weights)
    gram = (space.basis.astype(np.float64) * space.weights) @ space.basis.T.astype(np.float64)
    assert np.allclose(gram, np.eye(5), atol=1e-5)
    assert np.all(np.diff(space.eigenvalues) <= 0)


def test_samples_inside_the_span_have_no_residual(samples):
    space = fit_pca(samples, 5, np.linspace(0.5, 2.0, samples.shape[1]))
    for sample in samples[:5]:
        assert space.norm(space.residual(sample)) <= 1e-5 * space.norm(sample - space.mean)


def test_eigenvalues_are_the_variance_along_components(samples):
    space = fit_pca(samples, 5)
    coefficients = np.array([space.project(s) for s in samples])
    assert np.allclose(coefficients.var(axis=0, ddof=1), space.eigenvalues, rtol=1e-4)


def test_component_count_is_bounded_by_the_samples(samples):
    with pytest.raises(ValueError):
        fit_pca(samples, 40)
