"""The examples run: the single-file PyTorch PPO takes two updates against a
real server's training plane."""

import pathlib
import re
import subprocess
import sys

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"


def test_the_ppo_example_takes_two_updates(server):
    out = subprocess.run(
        [
            sys.executable,
            str(EXAMPLES / "ppo.py"),
            "--server", server.address,
            "--trainer-token", server.trainer_token,
            "--episodes", "4", "--robots", "2", "--steps", "16",
            "--updates", "2", "--epochs", "1", "--minibatches", "2",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    lines = re.findall(r"^update (\d+): (\d+) agent-steps", out.stdout, re.M)
    assert lines == [("1", "128"), ("2", "256")], out.stdout
