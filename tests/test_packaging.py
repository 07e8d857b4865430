"""Every data file massol reads at run time ships with the installed package.

Run against the built wheel (``.ci/run`` installs it into a fresh venv), a file
that the wheel's package-data leaves out fails here, not in a user's hands.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

import pytest

import massol

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"  # the repository's configs (a link into the package's data folder)


def _data():
    return resources.files("massol") / "data"


def _where() -> str:
    return f"(massol imported from {Path(massol.__file__).parent})"


def _installed(rel: str):
    f = _data().joinpath(rel)
    assert f.is_file(), f"massol/data/{rel} is missing from the installed package {_where()}"
    return f


# Files read by name in the code: the CLI's built-in configs, the landing tables, the category lists.
@pytest.mark.parametrize("rel", [
    "configs/fig3_3.toml",
    "configs/ch5_real_10x10.toml",
    "configs/ch6_real_10x10.toml",
    "landing/places205.toml",
    "landing/places365.toml",
    "landing/imagenet1k.toml",
    "landing/landcover.toml",
    "places205_categories.txt",
    "places365_categories.txt",
])
def test_named_data_file_is_installed(rel):
    text = _installed(rel).read_text()
    if rel.endswith(".toml"):
        tomllib.loads(text)
    else:
        assert text.split(), f"massol/data/{rel} is empty {_where()}"


def test_landcover_weights_are_installed():
    import numpy as np

    with _installed("landcover/landcover.npz").open("rb") as f, np.load(f) as z:
        assert {"mean", "std", "w1", "b1", "w2", "b2", "classes"} <= set(z.files), f"landcover.npz incomplete {_where()}"


def test_every_repository_config_is_installed():
    names = sorted(p.name for p in CONFIGS.glob("*.toml"))
    assert names, f"no configs found at {CONFIGS}"
    for name in names:
        assert _installed(f"configs/{name}").read_text() == (CONFIGS / name).read_text(), \
            f"installed configs/{name} differs from the repository's {_where()}"


def test_builtin_landing_tables_load():
    from massol.landing.sites import BUILTIN_TABLES, load_weights

    for name in BUILTIN_TABLES:
        _installed(f"landing/{name}.toml")
        load_weights(name)


def test_category_lists_load():
    from massol.vision.classifier import places205_categories, places365_categories

    assert len(places205_categories()) == 205
    assert len(places365_categories()) == 365


def test_every_source_data_file_is_installed():
    """With the source tree at hand, nothing in ``src/massol/data`` is left out of the install."""
    source = CONFIGS.resolve().parent
    if not (source / "places365_categories.txt").is_file():
        pytest.skip(f"no source data folder at {source}")
    missing = [p.relative_to(source).as_posix() for p in sorted(source.rglob("*"))
               if p.is_file() and "__pycache__" not in p.parts
               and not _data().joinpath(p.relative_to(source).as_posix()).is_file()]
    assert not missing, f"data files missing from the installed package {_where()}: {', '.join(missing)}"
