"""Every registered model trains; losses, KL and the factored sampling are right."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from vgiga.config import (
    ConfigError,
    GigaConfig,
    InferenceConfig,
    ModelConfig,
    TrainConfig,
    VgigaConfig,
    VgigaCvaeConfig,
    from_dict,
    to_dict,
)
from vgiga.dataset import PER_GRASP, GraspDataset, SceneGroupDataset, make_item, read_dataset
from vgiga.inference import centre_mask, centre_points, gather_features
from vgiga.models import (
    UnknownModelError,
    build_model,
    default_config,
    kl_gaussians,
    kl_standard,
    known_models,
    nearest_yaw_labels,
)
from vgiga.networks import sample_planes
from vgiga.rotations import flip_z, rotation_loss, symmetric_rotation_features
from vgiga.synthetic import demo_tsdf

# narrow vgiga-cvae shapes (experiments/fast-plain.toml): a narrower U-Net, 16-d latent,
# 3 decoder blocks with z entering before the last
FAST = {"unet_start_filters": 16, "latent_dim": 16, "n_blocks": 3, "latent_block": 2}


def _batch(dataset_dir, n=8, occ=256, rows=None):
    arrays = read_dataset(dataset_dir)
    rows = np.arange(n) if rows is None else rows
    ds = GraspDataset(arrays, rows, occ, seed=0)
    return next(iter(DataLoader(ds, batch_size=len(rows))))


@pytest.mark.quick
def test_registry_lists_the_three_models_and_rejects_unknown_names():
    assert {"giga", "vgiga", "vgiga-cvae"} <= set(known_models())
    with pytest.raises(UnknownModelError, match="known models: giga, vgiga, vgiga-cvae"):
        default_config("vgn")


@pytest.mark.quick
def test_config_rejects_unknown_keys_and_wrong_types():
    with pytest.raises(ConfigError, match="unknown key"):
        from_dict(ModelConfig, {"name": "vgiga", "latent": 64})
    with pytest.raises(ConfigError, match=r"VgigaConfig\.latent_dim: expected an integer"):
        from_dict(ModelConfig, {"name": "vgiga", "latent_dim": "64"})
    with pytest.raises(ConfigError, match="one of"):
        from_dict(ModelConfig, {"name": "vgiga-cvae", "prior": "gmm"})
    with pytest.raises(ConfigError, match=r"'name' must be one of \['giga', 'vgiga', "
                                          r"'vgiga-cvae'\], got None"):
        from_dict(ModelConfig, {"c_dim": 8})


@pytest.mark.quick
def test_each_model_has_its_own_config_class_chosen_by_name():
    """A key only another model has is refused (it would be ignored), naming the keys."""
    assert type(from_dict(ModelConfig, {"name": "giga"})) is GigaConfig
    assert type(from_dict(ModelConfig, {"name": "vgiga"})) is VgigaConfig
    assert type(from_dict(ModelConfig, {"name": "vgiga-cvae"})) is VgigaCvaeConfig
    assert isinstance(default_config("giga"), GigaConfig)
    assert default_config("vgiga-cvae").kl_weight == 0.01
    assert default_config("vgiga").kl_weight == 0.1
    with pytest.raises(ConfigError, match=r"GigaConfig: unknown key\(s\) \['latent_dim'\]"):
        from_dict(ModelConfig, {"name": "giga", "latent_dim": 16})
    with pytest.raises(ConfigError, match=r"VgigaConfig: unknown key\(s\) \['prior'\]"):
        from_dict(ModelConfig, {"name": "vgiga", "prior": "standard"})
    with pytest.raises(ConfigError, match=r"GigaConfig: .*latent_dim.*known keys are"):
        default_config("giga", latent_dim=16)
    with pytest.raises(ConfigError, match="model 'vgiga' has a VgigaConfig"):
        from_dict(GigaConfig, {"name": "vgiga"})


@pytest.mark.quick
def test_configs_written_with_the_single_config_class_still_load():
    """Before each model had its own class, every checkpoint and run held every key,
    with the old defaults where its model did not use them: those are dropped."""
    old_giga = {"name": "giga", "c_dim": 32, "latent_dim": 64, "latent_block": 0,
                "kl_weight": 0.1, "train_samples": 10, "prior": "learned",
                "prior_quality_samples": 4, "predict_width": True}
    assert from_dict(ModelConfig, old_giga) == GigaConfig()
    old_vgiga = {"name": "vgiga", "predict_width": False, "prior": "learned",
                 "prior_quality_samples": 4}
    assert from_dict(ModelConfig, old_vgiga) == VgigaConfig()
    with pytest.raises(ConfigError, match=r"GigaConfig: unknown key\(s\) \['latent_dim'\]"):
        from_dict(ModelConfig, {**old_giga, "latent_dim": 16})  # a value it did not ignore
    train = from_dict(TrainConfig, {"dataset": "d", "model": old_giga})
    assert train.model == GigaConfig()
    assert "latent_dim" not in to_dict(train)["model"]


@pytest.mark.quick
def test_latent_block_must_name_a_decoder_block():
    from_dict(ModelConfig, {"name": "vgiga", "n_blocks": 3, "latent_block": 2}).validate()
    for bad in (3, -1):
        with pytest.raises(ConfigError, match=r"latent_block must be in \[0, n_blocks - 1 = 2\]"):
            from_dict(ModelConfig, {"name": "vgiga", "n_blocks": 3,
                                    "latent_block": bad}).validate()


@pytest.mark.quick
def test_z_before_a_later_block_leaves_the_first_blocks_latent_free():
    """With latent_block k, the grasp decoder's first k blocks see the centre only: the
    latent input changes nothing before block k (so inference runs them once per centre)."""
    model = build_model(default_config("vgiga-cvae", **FAST)).eval()
    dec = model.grasp_decoder
    for p in dec.parameters():
        p.data.normal_(0, 0.1)
    seen = []
    hook = dec.blocks[FAST["latent_block"] - 1].register_forward_hook(
        lambda _m, _i, out: seen.append(out.clone()))
    pts, feats = torch.rand(7, 3) - 0.5, torch.randn(7, model.feat_dim)
    with torch.no_grad():
        a = dec(pts, feats, torch.randn(7, FAST["latent_dim"]))
        b = dec(pts, feats, torch.randn(7, FAST["latent_dim"]))
    hook.remove()
    assert torch.equal(seen[0], seen[1]) and not torch.allclose(a, b)


@pytest.mark.quick
def test_paper_defaults():
    cfg = default_config("vgiga")
    assert (cfg.latent_dim, cfg.kl_weight, cfg.train_samples) == (64, 0.1, 10)
    assert not cfg.predict_width and default_config("giga").predict_width


@pytest.mark.parametrize(("name", "overrides"), [
    *[(name, {}) for name in known_models()], ("vgiga", FAST), ("vgiga-cvae", FAST)])
def test_every_registered_model_trains_two_steps(name, overrides, tiny_dataset):
    model = build_model(default_config(name, **overrides))
    opt = torch.optim.Adam(model.parameters(), lr=2e-4)
    batch = _batch(tiny_dataset, n=4)
    gen = torch.Generator().manual_seed(0)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    for _ in range(2):
        out = model.loss(batch, gen)
        assert torch.isfinite(out.loss)
        opt.zero_grad()
        out.loss.backward()
        opt.step()
    changed = [k for k, v in model.state_dict().items() if not torch.equal(v, before[k])]
    assert any(k.startswith("encoder.") for k in changed)
    assert out.quality.shape == out.target.shape
    prob, target = model.eval_quality(batch, gen)
    assert prob.shape == target.shape and ((prob >= 0) & (prob <= 1)).all()


@pytest.mark.parametrize("name", known_models())
def test_loss_falls_on_one_fixed_batch(name, tiny_dataset):
    torch.manual_seed(1)
    # narrower encoder than the default, to keep 50 steps cheap on two shared cores
    model = build_model(default_config(name, c_dim=8, unet_start_filters=8))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    batch = _batch(tiny_dataset, n=6, occ=256)
    losses = []
    for step in range(50):
        out = model.loss(batch, torch.Generator().manual_seed(step))
        opt.zero_grad()
        out.loss.backward()
        opt.step()
        losses.append(float(out.loss.detach()))
    assert np.mean(losses[-5:]) < 0.6 * np.mean(losses[:5]), losses


@pytest.mark.quick
def test_rotation_loss_is_sign_and_flip_invariant():
    q = torch.nn.functional.normalize(torch.randn(5, 4), dim=-1)
    targets = torch.stack([q, flip_z(q)], dim=1)
    for pred in (q, -q, flip_z(q), -flip_z(q)):
        assert torch.allclose(rotation_loss(pred, targets), torch.zeros(5), atol=1e-6)
    other = torch.nn.functional.normalize(torch.randn(5, 4), dim=-1)
    assert (rotation_loss(other, targets) > 1e-3).all()
    f = symmetric_rotation_features(q)
    for g in (-q, flip_z(q)):
        assert torch.allclose(symmetric_rotation_features(g), f, atol=1e-6)


def _yaw_about_z(deg: float) -> torch.Tensor:
    h = np.radians(deg) / 2.0
    return torch.tensor([0.0, 0.0, float(np.sin(h)), float(np.cos(h))])


@pytest.mark.quick
def test_prior_samples_take_the_outcome_of_the_tried_yaw_they_land_on():
    # tried yaws 0, 30, ..., 150 deg about z; only the 60-degree one succeeded
    yaws = torch.stack([_yaw_about_z(30.0 * k) for k in range(6)])
    yaw_rot = torch.stack([yaws, flip_z(yaws)], dim=1)[None]  # (1, 6, 2, 4)
    success = torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
    samples = torch.stack([
        _yaw_about_z(66.0),  # nearest 60 (6 deg): success
        -_yaw_about_z(55.0),  # sign flip, 5 deg from 60: success
        _yaw_about_z(60.0 + 180.0),  # the gripper flip of 60: success
        _yaw_about_z(85.0),  # nearest 90: its failure
        # 60 deg about z, then tilted 40 deg about x: off every tried yaw -> failure
        torch.nn.functional.normalize(torch.tensor([0.3420 * 0.866, 0.3420 * 0.5,
                                                    0.9397 * 0.5, 0.9397 * 0.866]), dim=0),
    ])[None]
    labels = nearest_yaw_labels(samples, yaw_rot, success, 15.0)
    assert labels.tolist() == [[1.0, 1.0, 1.0, 0.0, 0.0]]


@pytest.mark.quick
def test_kl_terms_are_the_closed_form_gaussian_kl():
    mu_q, lv_q = torch.randn(7, 64), torch.randn(7, 64)
    mu_p, lv_p = torch.randn(7, 64), torch.randn(7, 64)
    dq = torch.distributions.Normal(mu_q, torch.exp(0.5 * lv_q))
    dp = torch.distributions.Normal(mu_p, torch.exp(0.5 * lv_p))
    ref = torch.distributions.kl_divergence(dq, dp).sum(-1)
    assert torch.allclose(kl_gaussians(mu_q, lv_q, mu_p, lv_p), ref, rtol=1e-5)
    std = torch.distributions.Normal(torch.zeros(64), torch.ones(64))
    assert torch.allclose(kl_standard(mu_q, lv_q),
                          torch.distributions.kl_divergence(dq, std).sum(-1), rtol=1e-5)
    assert torch.allclose(kl_standard(torch.zeros(3, 8), torch.zeros(3, 8)), torch.zeros(3))


def test_voxel_centre_gather_equals_bilinear_sampling():
    model = build_model(default_config("giga"))
    with torch.no_grad():
        planes = model.encode(torch.from_numpy(demo_tsdf())[None])
        index = np.argwhere(centre_mask(demo_tsdf(), InferenceConfig()))[::7]
        pts = torch.from_numpy(centre_points(index))
        bilinear = sample_planes(planes, pts[None])[0]
        gathered = gather_features(planes, 0, torch.from_numpy(index))
    assert torch.allclose(bilinear, gathered, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name,overrides", [
    ("vgiga", {}), ("vgiga-cvae", {}), ("vgiga-cvae", {"prior": "standard"}),
    # z entering a later block (the first blocks run once per centre), and the last one
    ("vgiga-cvae", FAST), ("vgiga", {"latent_block": 4}),
])
def test_factored_sampling_equals_the_straightforward_computation(name, overrides):
    cfg = default_config(name, **overrides)
    model = build_model(cfg).eval()
    # non-zero second layers, so the residual branches matter
    for p in model.parameters():
        p.data.normal_(0, 0.1)
    n = 1100  # more than one chunk of centres at n = 10
    pts = torch.rand(n, 3) - 0.5
    feats = torch.randn(n, model.feat_dim)
    with torch.inference_mode():
        a = model.sample_grasps(pts, feats, 10, 0.7, torch.Generator().manual_seed(5))
        b = model.sample_grasps(pts, feats, 10, 0.7, torch.Generator().manual_seed(5),
                                factored=False)
    assert torch.allclose(a.quality, b.quality, rtol=1e-5, atol=1e-5)
    assert torch.allclose(a.rotation, b.rotation, rtol=1e-5, atol=1e-5)
    if a.width is not None:
        assert torch.allclose(a.width, b.width, rtol=1e-5, atol=1e-5)


@pytest.mark.quick
def test_grouped_items_give_the_same_loss_as_single_items(tiny_dataset):
    arrays = read_dataset(tiny_dataset)
    rows = np.flatnonzero(arrays.grasp_scene == 0)[:5]
    grouped = make_item(arrays, rows, np.random.default_rng(0), 128, augment=True)
    singles = {k: (v if k in PER_GRASP else v.unsqueeze(0).expand(len(rows), *v.shape))
               for k, v in grouped.items()}
    model = build_model(default_config("giga", c_dim=8, unet_start_filters=8))
    a = model.loss({k: v.unsqueeze(0) for k, v in grouped.items()}, None)
    b = model.loss(singles, None)
    assert torch.allclose(a.loss, b.loss, rtol=1e-5)
    ds = SceneGroupDataset(arrays, np.arange(arrays.label.size), 5, 64, seed=0)
    assert len(ds) == 4 * 5  # 24 points per scene -> 5 groups of 5 (one filled up)
    assert set(np.concatenate(ds.groups)) == set(range(arrays.label.size))
    assert all(len(set(arrays.grasp_scene[g])) == 1 for g in ds.groups)


@pytest.mark.quick
def test_model_card_names_shapes_that_depart_from_giga_and_the_paper(tmp_path):
    import json

    from vgiga.checkpoint import CARD_JSON, save_random_checkpoint

    fast = save_random_checkpoint(tmp_path / "f" / "1", "vgiga-cvae", **FAST)
    lines = json.loads((fast / CARD_JSON).read_text())["departures_from_paper"]
    for says in ("U-Net start filters 16 (GIGA: 32)", "3 residual blocks (GIGA: 5)",
                 "Latent size 16 (paper default: 64)", "before block 3 of 3"):
        assert any(says in line for line in lines), says
    default = save_random_checkpoint(tmp_path / "d" / "1", "vgiga-cvae")
    text = (default / CARD_JSON).read_text()
    assert "U-Net start filters" not in text and "Latent size" not in text
