"""The cell configuration: cell.toml documents exactly the defaults; bad files give one clear line."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.config import CellConfig, load_config, render_default_toml
from core.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_cell_toml_is_the_documented_defaults():
    assert (ROOT / "cell.toml").read_text() == render_default_toml()
    cfg = load_config(ROOT / "cell.toml")
    assert cfg.grasp == CellConfig().grasp and cfg.workspace == CellConfig().workspace
    assert cfg.source == str(ROOT / "cell.toml")


def test_every_field_is_commented():
    lines = render_default_toml().splitlines()
    for i, line in enumerate(lines):
        if "=" in line and not line.startswith("#") and not line.startswith("["):
            assert lines[i - 1].startswith("# ") and len(lines[i - 1]) > 4, f"no comment above {line!r}"


def test_partial_file_overrides_only_what_it_names(tmp_path):
    p = tmp_path / "cell.toml"
    p.write_text("[grasp]\ncup_radius_m = 0.02\nw_theta = 1\n")
    cfg = load_config(p)
    assert cfg.grasp.cup_radius_m == 0.02 and cfg.grasp.w_theta == 1.0
    assert cfg.grasp.psi == CellConfig().grasp.psi
    assert cfg.segmentation == CellConfig().segmentation


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[grasp]\ncup_radius = 0.02\n", "unknown configuration key: grasp.cup_radius"),
        ("[nonsense]\n", "unknown configuration key: nonsense"),
        ('[grasp]\ncup_radius_m = "big"\n', "grasp.cup_radius_m: expected a finite number"),
        ("[grasp]\npsi = 2.5\n", "grasp.psi: expected an integer"),
        ("[grasp]\npsi = 99\n", "grasp.psi must lie in"),
        ("[grasp]\nw_theta = -1\n", "grasp weights must be finite, non-negative"),
        ("[grasp]\nw_theta = 1\nweight_angle = 1\n", "are the same field: keep w_theta"),
        ("[grasp]\ncup_radius_m = 0\n", "grasp.cup_radius_m must be positive"),
        ("[grasp]\ndelta_deg = 90\n", "grasp.delta_deg must lie in"),
        ('[segmentation]\nbackend = "magic"\n', "segmentation.backend: 'magic' is not one of"),
        ("[workspace]\nmin = [0, 0]\n", "workspace.min: expected a list of 3 numbers"),
        ("[workspace]\nmin = [1, 1, 1]\n", "workspace.min must be below workspace.max"),
        ("grasp = 3\n", "grasp: expected a table"),
        ("[grasp\n", "not valid TOML"),
    ],
)
def test_bad_files(tmp_path, text, message):
    p = tmp_path / "cell.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=message) as e:
        load_config(p)
    assert "\n" not in str(e.value)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="configuration file not found"):
        load_config(tmp_path / "nope.toml")


def test_the_former_weight_names_are_read_with_a_warning(tmp_path, capsys):
    p = tmp_path / "old.toml"
    p.write_text("[grasp]\nweight_angle = 2\nweight_distance = 1\nweight_count = 1\n")
    cfg = load_config(p)
    assert (cfg.grasp.w_theta, cfg.grasp.w_d, cfg.grasp.w_g) == (2.0, 1.0, 1.0)
    err = capsys.readouterr().err
    assert "grasp.weight_angle is deprecated, read as grasp.w_theta" in err
