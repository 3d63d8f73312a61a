"""tools/fuzz_api.py's arguments and report (the fuzz and load runs themselves are `make fuzz`, `make load`)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parent.parent / "tools"


def _tool(name: str):
    sys.path.insert(0, str(TOOLS))
    try:
        spec = importlib.util.spec_from_file_location(name, TOOLS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(TOOLS))


def test_fuzz_arguments_are_checked_and_the_token_goes_only_to_the_controller(tmp_path) -> None:
    fuzz = _tool("fuzz_api")
    args = fuzz.parse_args(["--max-examples", "5", "--seed", "7"])
    assert args.runs == ["viewer", "controller"]
    viewer = fuzz.st_command(args, "viewer", "http://127.0.0.1:1", None, tmp_path / "v.har")
    controller = fuzz.st_command(args, "controller", "http://127.0.0.1:1", "tok", tmp_path / "c.har")
    assert "Authorization: Bearer tok" in controller and not any("Authorization" in a for a in viewer)
    for cmd, mode in ((viewer, "all"), (controller, "positive")):
        assert cmd[cmd.index("--mode") + 1] == mode and cmd[cmd.index("--checks") + 1] == "all"
        assert cmd[cmd.index("--max-response-time") + 1] == "1" and cmd[cmd.index("--seed") + 1] == "7"
    for bad in (["--max-examples", "0"], ["--runs", "admin"], ["--max-response-time", "0"]):
        with pytest.raises(SystemExit):
            fuzz.parse_args(bad)


def test_fuzz_report_counts_cases_failures_and_statuses(tmp_path) -> None:
    fuzz = _tool("fuzz_api")
    har = tmp_path / "run.har"
    har.write_text(json.dumps({"log": {"entries": [
        {"request": {"headers": [{"name": "Authorization", "value": "Bearer x"}]}, "response": {"status": 403},
         "time": 12.5},
        {"request": {"headers": []}, "response": {"status": 401}, "time": 3.0},
    ]}}))
    stdout = ("Failures:\n  ❌ ST112 Response time limit exceeded: 2\n\nTest cases:\n"
              "  109 generated, 4 found 4 unique failures, 4 skipped\n")
    out = fuzz.summarise(stdout, har)
    assert out["cases_generated"] == 109 and out["cases_failed"] == 4 and out["cases_skipped"] == 4
    assert out["failures"] == {"ST112 Response time limit exceeded": 2}
    assert out["statuses"] == {"401": 1, "403": 1} and out["requests_with_authorization"] == 1
    assert out["slowest_ms"] == 12.5
    passed = fuzz.summarise("Test cases:\n  350 generated, 350 passed\n", tmp_path / "missing.har")
    assert passed["cases_generated"] == 350 and passed["cases_failed"] == 0 and passed["requests"] == 0
