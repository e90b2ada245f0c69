"""One registry; external packages add architectures through the entry-point group."""

import importlib
import textwrap

import pytest

from effcompare.architectures import registry
from effcompare.paths import ARCHITECTURE_DIR


def test_builtins_registered():
    assert {"dc_pump", "electric"} <= set(registry.names())
    for name in registry.names():
        arch, ps = registry.resolve_architecture(name)
        assert arch.name == ps.architecture == name
        assert registry.default_params_file(name).exists()


def test_entry_point_plugin_is_loaded(tmp_path, monkeypatch):
    pkg = tmp_path / "effcompare_plugin_demo.py"
    pkg.write_text(textwrap.dedent(f'''
        from pathlib import Path
        from effcompare.architectures.dc_pump import DCPump

        class DemoPump(DCPump):
            name = "demo_pump"
            description = "plug-in test: the DC pump under another name"
            default_params = Path({str(tmp_path / "demo_pump.toml")!r})
    '''))
    toml = (ARCHITECTURE_DIR / "dc_pump.toml").read_text()
    toml = toml.replace('architecture = "dc_pump"', 'architecture = "demo_pump"').replace(
        'name = "dc_pump"', 'name = "demo_pump"'
    )
    toml = toml.replace(
        'include = ["vehicle_compact_loader.toml"]',
        f"include = [{str(ARCHITECTURE_DIR / 'vehicle_compact_loader.toml')!r}]",
    )
    toml = toml.replace('file = "data/', f'file = "{ARCHITECTURE_DIR}/data/')
    (tmp_path / "demo_pump.toml").write_text(toml)
    dist = tmp_path / "effcompare_plugin_demo-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: effcompare-plugin-demo\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[effcompare.architectures]\ndemo_pump = effcompare_plugin_demo:DemoPump\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    monkeypatch.setattr(registry, "_ENTRY_POINTS_LOADED", False)
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    monkeypatch.setattr(registry, "_DEFAULT_FILES", dict(registry._DEFAULT_FILES))
    assert "demo_pump" in registry.names()
    arch, ps = registry.resolve_architecture("demo_pump")
    assert type(arch).__name__ == "DemoPump" and ps.architecture == "demo_pump"


def test_unknown_architecture_message():
    from effcompare.errors import InputError

    with pytest.raises(InputError, match="dc_pump"):
        registry.resolve_architecture("dc_pum")


@pytest.mark.parametrize("ref", ["dc_pump", "electric", "valve_hydrostatic", "valve_hydrostatic_ls.toml"])
def test_evaluate_returns_what_the_core_reads(ref):
    """The contract of base.Architecture, evaluated once (not compiled) at the standby state: one
    derivative per declared state, every loss category, the signals the core reads by name."""
    import jax.numpy as jnp

    from effcompare.energy import CATEGORIES
    from effcompare.mechanics import Inputs

    arch, ps = registry.resolve_architecture(ref if ref in registry.names() else str(ARCHITECTURE_DIR / ref))
    p = ps.tree()
    z = jnp.asarray(0.0)
    inp = Inputs(z, z, z, z, z, jnp.asarray(157.0), z, jnp.asarray(0.6))
    x = arch.initial_state(p, inp, z)
    ev = arch.evaluate(x, z, z, inp, p)
    assert x.shape == ev.dx.shape == (len(arch.state_names),) and len(arch.state_scale) == len(arch.state_names)
    assert set(ev.losses) == set(CATEGORIES)
    missing = set(arch.required_signals()) - set(ev.signals)
    assert not missing, f"{ref} does not return the signals {sorted(missing)}"
