"""The ``relnav`` entry points and diagnostics: ``python -m relnav``, ``--version``,
``-v`` / ``--log-level`` (logging to stderr, results on stdout), argument errors as one line."""

from __future__ import annotations

from pathlib import Path

import pytest

from cli_support import SHORT, assert_one_line_error, relnav


def test_python_m_relnav_and_version():
    from importlib import metadata

    p = relnav("--version", timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == f"relnav {metadata.version('relnav')}", p.stdout + p.stderr


@pytest.mark.slow
def test_help_and_argument_errors():
    p = relnav("--help", timeout=60)
    assert p.returncode == 0 and "replay" in p.stdout and "--version" in p.stdout
    assert_one_line_error(relnav("frobnicate", timeout=60), "invalid choice", "see `relnav --help`")
    assert_one_line_error(relnav("run", timeout=60), "required", "see `relnav run --help`")
    assert_one_line_error(relnav("run", "configs/spin_x.toml", "--out", "x", "--log-level", "loud", timeout=60),
                          "--log-level")


@pytest.mark.slow
@pytest.mark.parametrize("flags, shown", [([], False), (["-v"], True), (["--log-level", "info"], True),
                                          (["--log-level", "error"], False)])
def test_verbosity_controls_the_diagnostics(tmp_path: Path, flags: list[str], shown: bool):
    p = relnav("run", "configs/white_noise.toml", "--out", str(tmp_path / "r"), "--no-figures", *flags, *SHORT)
    assert p.returncode == 0, p.stderr
    info = [ln for ln in p.stderr.splitlines() if ln.startswith("relnav: info: preflight:")]
    assert bool(info) == shown, p.stderr
    if shown:
        assert "MB" in info[0] and " s" in info[0]
    assert "RMS error" in p.stdout and "relnav: info" not in p.stdout


@pytest.mark.slow
def test_verbose_before_the_subcommand_too(tmp_path: Path):
    p = relnav("-v", "run", "configs/white_noise.toml", "--out", str(tmp_path / "r"), "--no-figures", *SHORT)
    assert p.returncode == 0 and "relnav: info: preflight:" in p.stderr, p.stderr
