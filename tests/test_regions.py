"""Soft-tissue regions (anatomy/regions.py): labels per tetrahedron, a material per region, the
per-tet arrays in the stage file, and one region reproducing the one-material model bit for bit."""
import copy
from pathlib import Path

import h5py
import numpy as np
import pytest

import brace_cli as bc
from brace_cli.anatomy.build import build_trunk
from brace_cli.anatomy.regions import REGIONS, region_names
from brace_cli.anatomy.subject import load_subject
from brace_cli.anatomy.trunk import read_trunk, tissue_material, with_tissue_material, write_trunk
from brace_cli.design.terms import TissueTerm
from brace_cli.errors import ConfigError
from brace_cli.geometry.triangles import closest_points
from brace_cli.io.config import VERTEBRAE, load_pipeline
from brace_cli.mechanics.energies.tissue import element_energies, lame_from_young, tet_reference

ROOT = Path(__file__).resolve().parent.parent
ALL = list(REGIONS)


def _trunk(regions, **over):
    cfg = load_pipeline(ROOT / "pipelines" / "coarse.yaml", {"tissue.regions": regions, **over})
    subject, text = load_subject(ROOT / "subjects" / "S1.yaml")
    trunk, _ = build_trunk(subject, text, cfg)
    return trunk, cfg


@pytest.fixture(scope="module")
def one():
    return _trunk([])


@pytest.fixture(scope="module")
def regional():
    return _trunk(ALL)


def test_one_region_reproduces_the_one_material_model_bitwise(one):
    """No region listed: every tet `trunk`, per-tet μ, λ equal to the scalars of the section, and
    the tissue term's energy, gradient and both Hessians identical bit for bit to the term made
    with the scalars (the model before regions)."""
    trunk, cfg = one
    assert trunk.region_names == ["trunk"] and not np.any(trunk.tissue_region)
    mu, lam = lame_from_young(cfg["tissue"]["young_Pa"], cfg["tissue"]["poisson"])
    assert trunk.material["mu_Pa"] == mu and trunk.material["lambda_Pa"] == lam
    assert np.all(trunk.tissue_mu == mu) and np.all(trunk.tissue_lambda == lam)
    q = np.arange(len(trunk.nodes))  # quantity i = node i
    a = TissueTerm(q, trunk.nodes, trunk.tets, mu, lam)
    b = TissueTerm(q, trunk.nodes, trunk.tets, trunk.tissue_mu, trunk.tissue_lambda)
    rng = np.random.default_rng(3)
    A = np.array([[1.01, 0.02, 0.0], [0.0, 0.99, 0.01], [0.0, 0.0, 1.0]])
    Y = trunk.nodes @ A + 1e-5 * rng.standard_normal(trunk.nodes.shape)
    assert np.isfinite(a.evaluate(Y, None, False).energy)
    ea, eb = a.evaluate(Y, None, True), b.evaluate(Y, None, True)
    assert ea.energy == eb.energy and np.array_equal(ea.grad, eb.grad)
    ha, hb = a.hessian(ea, Y, None, project=True)[0], b.hessian(eb, Y, None, project=True)[0]
    assert np.array_equal(ha.values, hb.values)
    acc_a, acc_b = np.zeros(64), np.zeros(64)  # the exact Hessian's compiled scatter, into one buffer
    flat = np.zeros((len(trunk.tets), 10, 3, 3), np.int64) + np.arange(9).reshape(3, 3)
    a.hessian(ea, Y, None, project=False)[0].add(acc_a, flat, -1)
    b.hessian(eb, Y, None, project=False)[0].add(acc_b, flat, -1)
    assert np.array_equal(acc_a, acc_b) and np.any(acc_a != 0)


def test_labels_follow_their_rules(regional):
    """Every region present; outer layer shallower than its thickness, cavities deeper than the
    ribs; the thoracic cavity between its levels, the abdominal one below the diaphragm."""
    trunk, cfg = regional
    names = trunk.region_names
    assert names == ["trunk"] + ALL == region_names(cfg["tissue"])
    counts = np.bincount(trunk.tissue_region, minlength=len(names))
    assert np.all(counts > 0), counts
    c = trunk.nodes[trunk.tets].mean(axis=1)
    depth = closest_points(trunk.nodes, trunk.skin_vertices, trunk.skin_faces)[1][trunk.tets].mean(axis=1)
    t = cfg["tissue"]
    lab = {n: trunk.tissue_region == i for i, n in enumerate(names)}
    assert depth[lab["outer_layer"]].max() < t["outer_layer"]["thickness_m"]
    d_rib = cfg["anatomy"]["ribs"]["skin_margin_over_height"] * 1.57 + t["thoracic_cavity"]["inside_ribs_m"]
    assert depth[lab["thoracic_cavity"]].min() >= d_rib
    ys = trunk.rest_translation[np.asarray(trunk.spine_bone_index)][:, 1]
    y_top, y_dia = (ys[VERTEBRAE.index(t["thoracic_cavity"][k])] for k in ("top_level", "bottom_level"))
    assert y_dia <= c[lab["thoracic_cavity"], 1].min() and c[lab["thoracic_cavity"], 1].max() <= y_top
    assert c[lab["abdominal_cavity"], 1].max() < y_dia
    assert depth[lab["abdominal_cavity"]].min() >= t["outer_layer"]["thickness_m"]


def test_per_region_materials_and_energy_from_the_file(regional, tmp_path):
    """Per-tet μ, λ are those of each tet's region; the stage file carries labels, names and the
    per-tet parameters (no single μ attribute), and the tissue energy recomputed from the file
    equals the sum over the regions of each one-material energy."""
    trunk, cfg = regional
    for i, name in enumerate(trunk.region_names):
        sec = cfg["tissue"] if name == "trunk" else cfg["tissue"][name]
        mu, lam = lame_from_young(sec["young_Pa"], sec["poisson"])
        sel = trunk.tissue_region == i
        assert np.all(trunk.tissue_mu[sel] == mu) and np.all(trunk.tissue_lambda[sel] == lam)
    assert "mu_Pa" not in trunk.material and trunk.material["model"] == "neohookean-logJ"
    with h5py.File(tmp_path / "t.h5", "w") as f:
        write_trunk(f, trunk, {})
    with h5py.File(tmp_path / "t.h5", "r") as f:
        back = read_trunk(f)
        assert f["tissue/region"].shape == (len(trunk.tets),) and f["tissue/mu_Pa"].dtype == np.float64
        assert [s.decode() for s in f["tissue/region_names"][()]] == trunk.region_names
        assert "mu_Pa" not in f["tissue/material"].attrs
    assert np.array_equal(back.tissue_region, trunk.tissue_region) and back.region_names == trunk.region_names
    assert np.array_equal(back.tissue_mu, trunk.tissue_mu) and np.array_equal(back.tissue_lambda, trunk.tissue_lambda)
    rng = np.random.default_rng(5)
    x = back.nodes + 1e-3 * rng.standard_normal(back.nodes.shape)
    Dm_inv, V = tet_reference(back.nodes, back.tets)
    total = element_energies(x, back.tets, Dm_inv, V, back.tissue_mu, back.tissue_lambda).sum()
    parts = 0.0
    for i in range(len(back.region_names)):
        sel = back.tissue_region == i
        parts += element_energies(x, back.tets[sel], Dm_inv[sel], V[sel], back.tissue_mu[sel][0],
                                  back.tissue_lambda[sel][0]).sum()
    assert total == pytest.approx(parts, rel=1e-12)


def test_file_without_labels_reads_as_one_region(one, tmp_path):
    """A stage file of an older writer (no /tissue/region, /tissue/mu_Pa): one region `trunk`
    with the /tissue/material attributes."""
    trunk, _ = one
    with h5py.File(tmp_path / "old.h5", "w") as f:
        write_trunk(f, trunk, {})
        for k in ("region", "region_names", "mu_Pa", "lambda_Pa"):
            del f[f"tissue/{k}"]
    with h5py.File(tmp_path / "old.h5", "r") as f:
        back = read_trunk(f)
    assert back.region_names == ["trunk"] and not np.any(back.tissue_region)
    assert np.all(back.tissue_mu == trunk.material["mu_Pa"])
    assert np.all(back.tissue_lambda == trunk.material["lambda_Pa"])


def test_material_of_a_later_stage_comes_from_its_configuration(regional):
    """The labels are the mesh's; a later stage's configuration sets each region's material
    (so `--set tissue.thoracic_cavity.young_Pa=...` works at simulate)."""
    trunk, cfg = regional
    t = copy.deepcopy(cfg["tissue"])
    t["thoracic_cavity"]["young_Pa"] = 5000.0
    moved = with_tissue_material(trunk, t)
    i = trunk.region_names.index("thoracic_cavity")
    sel = trunk.tissue_region == i
    mu, _ = lame_from_young(5000.0, t["thoracic_cavity"]["poisson"])
    assert np.all(moved.tissue_mu[sel] == mu) and np.array_equal(moved.tissue_mu[~sel], trunk.tissue_mu[~sel])
    attrs, _ = tissue_material(t, np.zeros(3, np.int64), ["trunk"])
    assert attrs["young_Pa"] == t["young_Pa"]


def test_stage_chain_carries_the_labels(tmp_path):
    """bc.mesh writes the labels; init-brace and simulate carry them to their files."""
    over = {"tissue.regions": ALL, "mesh.max_volume_m3": 1e-3, "mesh.radius_edge_ratio": 6.0,
            "mesh.min_dihedral_deg": 0.0, "anatomy.skin.n_around": 12, "anatomy.skin.n_levels": 8}
    m = bc.mesh(ROOT / "subjects" / "S1.yaml", overrides=over)
    m.save(tmp_path / "mesh.h5")
    bc.init_brace(tmp_path / "mesh.h5").save(tmp_path / "brace.h5")
    with h5py.File(tmp_path / "mesh.h5") as a, h5py.File(tmp_path / "brace.h5") as b:
        assert np.array_equal(a["tissue/region"][()], b["tissue/region"][()])
        assert np.array_equal(a["tissue/mu_Pa"][()], b["tissue/mu_Pa"][()])
        assert len(set(a["tissue/region"][()].tolist())) == 4


def test_bad_region_names_are_config_errors():
    with pytest.raises(ConfigError, match="tissue.regions"):
        load_pipeline(None, {"tissue.regions": ["lungs"]})
    with pytest.raises(ConfigError, match="tissue.regions"):
        load_pipeline(None, {"tissue.regions": ["outer_layer", "outer_layer"]})
    with pytest.raises(ConfigError, match="tissue.outer_layer.poisson"):
        load_pipeline(None, {"tissue.outer_layer.poisson": 0.5})
