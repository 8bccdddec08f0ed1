"""Variant selection and plugin registration on import."""
import subprocess
import sys

import mitsuba as mi
import pytest

import npr_mi
from npr_mi import plugins


def test_default_variant_is_llvm_ad_rgb():
    assert mi.variant() == "llvm_ad_rgb"


def test_every_plugin_module_documents_its_parameters():
    # one plugin per file, each with Mitsuba's parameter table in its class docstring
    names = plugins.plugin_modules()
    assert {"blinn_phong", "gooch", "toon", "specular_only", "npr", "field_aov"} <= set(names)
    for name in names:
        mod = sys.modules[f"npr_mi.plugins.{name}"]
        docs = [getattr(v, "__doc__", "") or "" for v in vars(mod).values() if isinstance(v, type)]
        assert any(".. pluginparameters::" in d for d in docs), name


@pytest.mark.parametrize("name", ["blinn_phong", "gooch", "toon", "specular_only"])
def test_bsdf_plugins_load_by_name(name):
    bsdf = mi.load_dict({"type": name})
    assert isinstance(bsdf, mi.BSDF)


def test_unknown_variant_is_a_clear_error():
    with pytest.raises(ValueError, match="variant"):
        npr_mi.set_variant("no_such_variant")
    assert mi.variant() == "llvm_ad_rgb"


def test_env_variable_selects_variant(tmp_path):
    code = "import npr_mi, mitsuba as mi; print(mi.variant()); print(npr_mi.variant_error)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={"NPR_MI_VARIANT": "scalar_rgb", "PATH": ""}, cwd=tmp_path)
    # scalar_rgb has no autodiff: the import succeeds with no variant and says why in one line
    assert out.returncode == 0, out.stderr
    variant, reason = out.stdout.strip().split("\n")
    assert variant == "None" and reason.startswith("variant: 'scalar_rgb' has no autodiff")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={"NPR_MI_VARIANT": "llvm_ad_rgb", "PATH": ""}, cwd=tmp_path)
    assert out.stdout.split() == ["llvm_ad_rgb", "None"]



def test_no_top_level_plugins_package_is_installed(tmp_path):
    # run outside the repository so that only what is installed can be imported
    code = ("import importlib.util, npr_mi; "
            "print(importlib.util.find_spec('plugins') is None, npr_mi.plugins.__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "npr_mi.plugins"]


VARIANT_SWITCH = r"""
import numpy as np, mitsuba as mi, npr_mi
scene = lambda: mi.load_dict({"type": "scene", "integrator": {"type": "npr", "light": "dir:0,0,-1"},
    "s": {"type": "sphere", "bsdf": {"type": "gooch"}},
    "sensor": {"type": "perspective", "fov": 30, "film": {"type": "hdrfilm", "width": 8, "height": 8},
               "to_world": mi.ScalarTransform4f().look_at([0, 0, 5], [0, 0, 0], [0, 1, 0])}})
before = np.array(mi.render(scene()))
mi.set_variant("llvm_ad_mono")  # another variant, behind npr-mi's back: its plugins are not there
try:
    mi.load_dict({"type": "gooch"})
    print("mono-has-gooch")
except Exception:
    print("mono-lacks-gooch")
print(npr_mi.set_variant("llvm_ad_rgb"))  # back: the plugins are registered again
after = np.array(mi.render(scene()))
print("same-image", bool(np.array_equal(before, after)), float(before[4, 4].max()))
try:
    npr_mi.set_variant("cuda_ad_rgb")
    print("cuda-ok", mi.variant(), type(mi.load_dict({"type": "gooch"})).__name__)
    print(npr_mi.set_variant("llvm_ad_rgb"), type(mi.load_dict({"type": "gooch"})).__name__)
except ValueError as e:
    print("cuda-refused", str(e).startswith("variant: 'cuda_ad_rgb' cannot run on this machine"), mi.variant(),
          type(mi.load_dict({"type": "gooch"})).__name__)
"""


def test_switching_variants_registers_the_plugins_again(tmp_path):
    out = subprocess.run([sys.executable, "-c", VARIANT_SWITCH], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split("\n")
    assert lines[0] == "mono-lacks-gooch" and lines[1] == "llvm_ad_rgb"
    same, centre = lines[2].split()[1:]
    assert same == "True" and float(centre) > 0.05  # the centre pixel is shaded, identically
    if lines[3].startswith("cuda-refused"):  # no GPU here: one clean ValueError, nothing changed
        assert lines[3].split()[1:] == ["True", "llvm_ad_rgb", "GoochBSDF"]
    else:  # a GPU: the plugins load in the CUDA variant and again after switching back
        assert lines[3].split() == ["cuda-ok", "cuda_ad_rgb", "GoochBSDF"]
        assert lines[4].split() == ["llvm_ad_rgb", "GoochBSDF"]


def test_cuda_variant_from_the_environment_is_a_clean_error_or_works(tmp_path):
    code = "import npr_mi, mitsuba as mi; print(npr_mi.variant_error is None, mi.variant())"
    env = {"NPR_MI_VARIANT": "cuda_ad_rgb", "PATH": ""}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr
    ok, variant = out.stdout.split()
    assert (ok, variant) in (("True", "cuda_ad_rgb"), ("False", "None"))
