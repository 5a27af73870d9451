"""vs-perf's PandaReach-v3 interpreter: $VS_PANDA_PYTHON first, then the cached venv, created only on request.

The venv builder is replaced by one that writes a stand-in interpreter, so the choice, the
caching and the rebuild of an interrupted install are checked without network or pip.
"""

import json
import os
import sys

import pytest

from benchmarks.cli import perf_main
from benchmarks.perf.panda_venv import PANDA_GYM, _constraints_sha, panda_python, venv_dir
from benchmarks.perf.main import format_table


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.delenv("VS_PANDA_PYTHON", raising=False)
    return str(tmp_path)


def _fake_creator(calls):
    def create(d, log):
        calls.append(d)
        os.makedirs(os.path.join(d, "bin"), exist_ok=True)
        os.symlink(sys.executable, os.path.join(d, "bin", "python"))
        with open(os.path.join(d, "complete.json"), "w") as f:
            json.dump({"requirement": PANDA_GYM, "constraints_sha256": _constraints_sha(), "packages": []}, f)

    return create


def test_the_venv_is_keyed_by_python_and_panda_gym_version(cache):
    d = venv_dir(cache)
    assert d.startswith(os.path.join(cache, "vs-env", "panda-gym-3.0.7-py"))
    assert d.endswith(f"py{sys.version_info[0]}.{sys.version_info[1]}")


def test_without_the_flag_nothing_is_created_and_the_message_names_the_flag(cache):
    calls = []
    python, why = panda_python(create=False, cache_home=cache, creator=_fake_creator(calls))
    assert python is None and calls == []
    assert "vs-perf --panda-venv" in why and "VS_PANDA_PYTHON" in why


def test_the_flag_creates_once_and_the_cache_is_reused(cache):
    calls = []
    python, why = panda_python(create=True, cache_home=cache, creator=_fake_creator(calls))
    assert python == os.path.join(venv_dir(cache), "bin", "python") and why.startswith("new cached venv")
    again, why2 = panda_python(create=True, cache_home=cache, creator=_fake_creator(calls))
    assert again == python and why2.startswith("cached venv") and len(calls) == 1
    # Next time, without the flag, the cached venv is used as well.
    assert panda_python(create=False, cache_home=cache)[0] == python


def test_an_interrupted_install_is_not_used(cache):
    d = venv_dir(cache)
    os.makedirs(os.path.join(d, "bin"))
    os.symlink(sys.executable, os.path.join(d, "bin", "python"))  # an interpreter, but no complete.json
    assert panda_python(create=False, cache_home=cache)[0] is None
    calls = []
    assert panda_python(create=True, cache_home=cache, creator=_fake_creator(calls))[0] is not None
    assert calls == [d]


def test_a_venv_made_under_other_constraints_is_rebuilt(cache):
    calls = []
    panda_python(create=True, cache_home=cache, creator=_fake_creator(calls))
    stamp = os.path.join(venv_dir(cache), "complete.json")
    with open(stamp) as f:
        doc = json.load(f)
    with open(stamp, "w") as f:
        json.dump(dict(doc, constraints_sha256="an older lock file"), f)
    python, why = panda_python(create=False, cache_home=cache)
    assert python is None and "out of date" in why
    assert panda_python(create=True, cache_home=cache, creator=_fake_creator(calls))[0] is not None and len(calls) == 2


def test_a_failed_install_is_reported_not_raised(cache):
    def broken(d, log):
        raise RuntimeError("pip install panda-gym==3.0.7 failed: no network")

    python, why = panda_python(create=True, cache_home=cache, creator=broken)
    assert python is None and "no network" in why


def test_vs_panda_python_overrides_the_cache(cache, monkeypatch):
    _fake_creator([])(venv_dir(cache), None)
    monkeypatch.setenv("VS_PANDA_PYTHON", sys.executable)
    assert panda_python(create=True, cache_home=cache) == (sys.executable, f"VS_PANDA_PYTHON={sys.executable}")
    monkeypatch.setenv("VS_PANDA_PYTHON", os.path.join(cache, "missing", "python"))
    python, why = panda_python(create=True, cache_home=cache)
    assert python is None and "does not exist" in why


def test_the_table_shows_every_figure_and_the_unavailable_reason():
    res = {"environment": {"analytic": {"vs_env/FreeCamera-v0": {"steps_per_s": 29073.4, "reset_ms": 3.374}},
                           "PandaReach-v3": {"unavailable": "no interpreter with panda-gym"}},
           "benchmark": {"workers": 2}}
    lines = format_table(res).splitlines()
    assert lines[0] == "environment" and lines[1] == "  analytic"
    assert lines[2].split() == ["vs_env/FreeCamera-v0", "steps_per_s", "29,073", "|", "reset_ms", "3.37"]
    assert lines[3].split(None, 1) == ["PandaReach-v3", "unavailable: no interpreter with panda-gym"]
    assert lines[4].split() == ["benchmark", "workers", "2"]


def test_vs_perf_documents_the_flag(capsys):
    with pytest.raises(SystemExit):
        perf_main(["--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "--panda-venv" in help_text and PANDA_GYM in help_text and "VS_PANDA_PYTHON" in help_text
