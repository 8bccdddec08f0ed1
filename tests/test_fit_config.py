"""Fit configs as data: the preset table, field docstrings, JSON configs and the fit verb's config options."""
import ast
import dataclasses
import inspect
import json
import re

import pytest

from npr_mi.cli import main
from npr_mi.fit import config as C
from npr_mi.fit.config import PRESET_DESCRIPTIONS, PRESET_TABLE, PRESETS, FitConfig, LossWeights, preset


def _flat(cfg: FitConfig) -> dict:
    """Every field of a config, loss weights as ``weights.<name>`` (an independent flattening)."""
    d = cfg.to_dict()
    w = d.pop("weights")
    d.update({f"weights.{k}": v for k, v in w.items()})
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


def test_default_config_is_the_default_preset():
    assert FitConfig() == preset("default")
    assert FitConfig().to_dict() == preset("default").to_dict()


def test_table_holds_complete_configs():
    fields = set(_flat(FitConfig())) - {"preset"}
    assert set(PRESET_TABLE) == fields  # one row per field, no stray rows
    for row in PRESET_TABLE.values():
        assert len(row) == len(PRESETS)
    for name in PRESETS:
        flat = _flat(preset(name))
        col = PRESETS.index(name)
        assert flat["preset"] == name
        assert {k: flat[k] for k in PRESET_TABLE} == {k: v[col] for k, v in PRESET_TABLE.items()}


def test_descriptions_say_exactly_what_differs_from_default():
    ref = _flat(preset("default"))
    for name in PRESETS:
        flat = _flat(preset(name))
        differs = sorted(k for k in PRESET_TABLE if flat[k] != ref[k])
        assert sorted(C.preset_differences(name)) == differs
        desc = PRESET_DESCRIPTIONS[name]
        for k in PRESET_TABLE:  # every differing field is named, no other field is
            named = re.search(rf"(?<![\w.]){re.escape(k)}=", desc) is not None  # not env_specular= for specular=
            assert named == (k in differs), (name, k)
    # the fast preset drops the refinement stage, and says so
    assert preset("fast").refine_iterations == 0 and preset("default").refine_iterations > 0
    assert "refine_iterations=0" in PRESET_DESCRIPTIONS["fast"]
    assert "no shading-refinement stage" in PRESET_DESCRIPTIONS["fast"]


@pytest.mark.parametrize("cls", [FitConfig, LossWeights])
def test_every_field_has_a_docstring_under_it(cls):
    tree = ast.parse(inspect.getsource(C))
    body = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == cls.__name__).body
    documented = set()
    for a, b in zip(body, body[1:]):
        if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant) \
                and isinstance(b.value.value, str) and len(b.value.value) > 10:
            documented.add(a.target.id)
    assert documented == {f.name for f in dataclasses.fields(cls)}


def test_from_dict_checks_every_key_and_value():
    cfg = FitConfig.from_dict({"batch_rays": 1024, "weights": {"tv_sigma": 0.0}}, base=preset("fast"))
    assert cfg.batch_rays == 1024 and cfg.weights.tv_sigma == 0.0
    assert cfg.weights.alpha == 1.0 and cfg.resolutions == (32, 64)  # the rest from the base
    assert FitConfig.from_dict(preset("quality").to_dict()) == preset("quality")
    bad = [({"batch_rayz": 1}, "batch_rayz"), ({"batch_rays": "8"}, "batch_rays"),
           ({"batch_rays": True}, "batch_rays"), ({"hull_carve": 1}, "hull_carve"),
           ({"lr_sigma": float("nan")}, "lr_sigma"), ({"resolutions": 64}, "resolutions"),
           ({"resolutions": [32, "x"]}, r"resolutions\[1\]"), ({"weights": {"beta": 1.0}}, "weights.beta"),
           ({"weights": {"alpha": -1.0}}, "weights.alpha"), ({"iterations": [1]}, "iterations"),
           ({"frozen": ["colour"]}, "frozen"), ({"sigma_init": 0.0}, "sigma_init"),
           ({"plateau": 1.0}, "plateau"), ({"plateau": -0.1}, "plateau"), ({"plateau_window": 1}, "plateau_window"),
           ({"weights": {"env_gradient": -1.0}}, "weights.env_gradient"),
           ({"normal_opacity": 1.0}, "normal_opacity"), ({"normal_opacity": -0.1}, "normal_opacity")]
    for d, key in bad:
        with pytest.raises(ValueError, match=f"^{key}"):
            FitConfig.from_dict(d)


def test_fit_print_config_and_config_file(tmp_path, capsys):
    assert main(["--quiet", "fit", "--preset", "fast", "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out) == preset("fast").to_dict()
    cfg = tmp_path / "my.json"
    cfg.write_text(json.dumps({"batch_rays": 512, "weights": {"entropy": 0.0}}))
    assert main(["fit", "--config", str(cfg), "--iterations", "1,2,3", "--print-config"]) == 0
    got = FitConfig.from_dict(json.loads(capsys.readouterr().out))
    assert got == preset("default").replace(batch_rays=512, iterations=(1, 2, 3),
                                            weights=LossWeights(entropy=0.0))
    # the printed config read back is the same config
    printed = tmp_path / "printed.json"
    printed.write_text(json.dumps(got.to_dict()))
    assert main(["fit", "--config", str(printed), "--print-config"]) == 0
    assert FitConfig.from_dict(json.loads(capsys.readouterr().out)) == got


@pytest.mark.parametrize("text,key", [('{"batch_rayz": 1}', "batch_rayz"), ('{"batch_rays": "x"}', "batch_rays"),
                                      ('{"weights": {"alpha": -2}}', "weights.alpha"), ("{oops", "not valid JSON"),
                                      ("[1, 2]", "expected an object")])
def test_fit_bad_config_is_one_line_naming_file_and_key(tmp_path, capsys, text, key):
    cfg = tmp_path / "bad.json"
    cfg.write_text(text)
    out = tmp_path / "f.npz"
    assert main(["fit", str(tmp_path), str(out), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("npr-mi: error: --config ") and str(cfg) in err[0]
    assert key in err[0]
    assert not out.exists()
    assert main(["fit", "--config", str(tmp_path / "missing.json"), "--print-config"]) == 2
    assert "missing.json" in capsys.readouterr().err


def test_fit_stage_line_says_when_a_stage_stopped_early():
    from npr_mi.cli import stage_line

    full = {"stage": 1, "resolution": 64, "iterations": 250, "planned": 250, "seconds": 12.34, "psnr": 30.126}
    assert stage_line(full) == "stage 1 64^3: 250 it, 12.3 s, train PSNR 30.13 dB"
    assert stage_line({**full, "iterations": 163}) == "stage 1 64^3: 163 of 250 it (loss flat), 12.3 s, train PSNR 30.13 dB"
    assert stage_line({**full, "psnr": float("nan")}).endswith("train PSNR n/a (no iterations)")
    # the stages after the grids say what they are
    assert stage_line({**full, "resolution": 128, "kind": "band"}).startswith("stage 1 128^3 band: 250 it")
    assert stage_line({**full, "kind": "refine"}).startswith("stage 1 64^3 refine: ")


def test_fit_help_lists_every_preset_with_what_it_changes(capsys):
    from npr_mi.cli import main

    with pytest.raises(SystemExit) as e:
        main(["fit", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for name in PRESETS:
        assert f"\n  {name}: " in out
    assert "dense: as default without the sparse band" in " ".join(out.split())
    assert "differs from default in band_factor=0" in " ".join(out.split())


def test_lean_is_dense_with_fewer_rays_and_steps():
    """``lean`` changes only the schedule of ``dense``: no band, half the rays, shorter stages, no
    occlusion and one-bounce grids, and no L1 albedo prior beside σ."""
    from npr_mi.fit.loop import stage_kinds

    lean, dense = preset("lean"), preset("dense")
    assert set(C.preset_differences("lean")) == {"iterations", "batch_rays", "refine_iterations", "band_factor",
                                                 "ambient_occlusion", "interreflection",
                                                 "weights.tv_albedo_l1_sigma"}
    assert lean.weights.tv_albedo_l1_sigma == 0 and dense.weights.tv_albedo_l1_sigma > 0
    assert not lean.ambient_occlusion and not lean.interreflection and dense.interreflection
    assert stage_kinds(lean) == stage_kinds(dense) == ["grid", "grid", "grid", "refine"]
    assert lean.batch_rays * 2 == dense.batch_rays and lean.resolutions == dense.resolutions
    assert sum(lean.iterations) + lean.refine_iterations < 0.8 * (sum(dense.iterations) + dense.refine_iterations)


def test_the_fit_shades_at_the_level_the_normal_aov_reads():
    """The fitting presets' ``normal_opacity`` is the normal AOV's level (the fit shades with the
    normal that the styles draw), and the frozen baselines keep each sample's own normal."""
    from npr_mi.field.march import NORMAL_OPACITY

    for name in ("fast", "default", "quality", "fine", "dense", "lean"):
        assert preset(name).normal_opacity == NORMAL_OPACITY, name
    assert preset("baseline").normal_opacity == preset("baseline-fast").normal_opacity == 0.0
