"""``GET /v1/shapes/{id}/field`` (what the pages draw) against a GP posterior computed here
with plain numpy from the shape's reported model, and ``GET /v1/shapes`` per key."""

from __future__ import annotations

import httpx
import numpy as np
from ui_helpers import KEY, OTHER_KEY, Served

from graspbandit.client import Client, observations_from_mask

GP = {"variance": 4e-5, "lengthscale": 0.03, "noise_floor": 1e-7}


def occluded_disk() -> tuple[dict, np.ndarray]:
    yy, xx = np.mgrid[0:14, 0:14]
    observed = yy < 9  # the top rows unobserved
    obs = observations_from_mask(
        (xx - 6.5) ** 2 + (yy - 6.0) ** 2 < 16, 0.01, noise=1e-6, observed=observed
    )
    return {"observations": obs, "gp": GP}, observed


def reference_posterior(obs: dict, gp: dict, observed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The SPEC §2 posterior mean and latent std on every cell, from scratch."""
    sdf = np.asarray(obs["sdf"], dtype=float)
    rows, cols = sdf.shape
    h, (x0, y0) = obs["resolution"], obs["origin"]
    rr, cc = np.mgrid[0:rows, 0:cols]
    cells = np.column_stack([x0 + cc.ravel() * h, y0 + rr.ravel() * h])
    X, y = cells[observed.ravel()], sdf.ravel()[observed.ravel()]
    mean = gp["mean"]
    assert mean["kind"] == "radial"

    def m(p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(p - np.asarray(mean["center"]), axis=1) - mean["radius"]

    def k(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        d2 = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
        return gp["variance"] * np.exp(-d2 / (2 * gp["lengthscale"] ** 2))

    K = k(X, X) + np.eye(len(X)) * (obs["noise"] + gp["noise_floor"])
    Ks = k(cells, X)
    mu = m(cells) + Ks @ np.linalg.solve(K, y - m(X))
    var = gp["variance"] - np.einsum("ij,ji->i", Ks, np.linalg.solve(K, Ks.T))
    return mu.reshape(rows, cols), np.sqrt(np.maximum(var, 0)).reshape(rows, cols)


def test_field_is_the_gp_posterior_on_the_grid(keyed_server: Served) -> None:
    body, observed = occluded_disk()
    with Client(keyed_server.url, api_key=KEY) as c:
        shape = c.create_shape(**body)
    r = httpx.get(
        f"{keyed_server.url}/v1/shapes/{shape.id}/field",
        params={"samples": 16},
        headers={"Authorization": f"Bearer {KEY}"},
    )
    assert r.status_code == 200, r.text
    field = r.json()
    gp = shape.gp.model_dump(mode="json")
    mu, sd = reference_posterior(body["observations"].model_dump(mode="json"), gp, observed)
    np.testing.assert_allclose(field["mean"], mu, atol=2e-7)  # the JSON rounds to 1e-7 m
    np.testing.assert_allclose(field["std"], sd, atol=2e-7)
    assert field["observed"] == observed.tolist()
    assert field["workspace"]["size"] == [14, 14]
    assert field["center_of_mass"] == list(shape.center_of_mass)
    # Sampled fields: standardised residuals of 16 fields over 196 cells have variance ≈ 1.
    samples = np.asarray(field["samples"])
    assert samples.shape == (16, 14, 14)
    z = (samples - mu) / np.maximum(sd, 1e-9)
    assert 0.6 < float(z[:, sd > 1e-4].var()) < 1.4
    # Unobserved cells are the uncertain ones.
    assert sd[~observed].mean() > 5 * sd[observed].mean()


def test_shape_list_and_field_are_per_key(keyed_server: Served) -> None:
    body, _ = occluded_disk()
    body["gp"] = {**GP, "lengthscale": 0.031}  # a shape of its own
    with Client(keyed_server.url, api_key=OTHER_KEY) as b:
        theirs = b.create_shape(**body)
    mine = httpx.get(
        f"{keyed_server.url}/v1/shapes", headers={"Authorization": f"Bearer {KEY}"}
    ).json()
    assert theirs.id not in [s["id"] for s in mine["items"]]
    listed = httpx.get(
        f"{keyed_server.url}/v1/shapes", headers={"Authorization": f"Bearer {OTHER_KEY}"}
    ).json()
    assert listed["items"][0]["id"] == theirs.id  # newest first
    r = httpx.get(
        f"{keyed_server.url}/v1/shapes/{theirs.id}/field",
        headers={"Authorization": f"Bearer {KEY}"},
    )
    assert r.status_code == 404 and r.json()["code"] == "shape_not_found"
    assert httpx.get(f"{keyed_server.url}/v1/shapes").status_code == 401
