"""Commands that only read what the models declare import no JAX (issue #24: ``list``, ``--help``
and ``params`` start in well under 2 s); the model modules take ``jax``/``jnp`` from
effcompare/deferred.py, which imports them on first use."""

import subprocess
import sys

_CODE = """
import contextlib, io, sys
from effcompare.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    try:
        main(["--help"])
    except SystemExit:
        pass
    assert main(["list"]) == 0
    assert main(["params", "valve_hydrostatic", "-o", sys.argv[1]]) == 0
assert "Parameters of dc_pump" in out.getvalue() and "Sizing axes of valve_hydrostatic" in out.getvalue()
print(sorted(m for m in sys.modules if m == "jax" or m.startswith(("jax.", "jaxlib", "effcompare.solver"))))
"""


def test_list_help_and_params_import_no_jax(tmp_path):
    res = subprocess.run([sys.executable, "-c", _CODE, str(tmp_path / "p.toml")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip().splitlines()[-1] == "[]"
    assert "Parameters of 'valve_hydrostatic'" in (tmp_path / "p.toml").read_text()


def test_deferred_names_are_the_modules_once_used():
    import jax
    import jax.numpy as jnp

    from effcompare import deferred, params, paramtree
    from effcompare.paths import ARCHITECTURE_DIR

    assert deferred.jnp.float64 is jnp.float64 and deferred.jax.vmap is jax.vmap
    assert params.ParamTree is paramtree.ParamTree
    ps = params.load_param_file(ARCHITECTURE_DIR / "dc_pump.toml")
    leaves = jax.tree_util.tree_leaves(ps.tree())  # a registered pytree: its leaves, not the tree itself
    assert len(leaves) == len(ps.params) and all(leaf.dtype == jnp.float64 for leaf in leaves)
