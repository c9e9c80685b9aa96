"""make gpu-check (bench/speed/gpu_check.py): without CUDA it says so and writes nothing; with --device cpu the
same code measures every model and variant at the smoke profile; train_step's autocast is the float32 step's
loss to bf16 rounding."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest
import torch

from bench.speed import gpu_check

needs_no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")


@needs_no_cuda
def test_without_cuda_it_says_so_exits_0_and_writes_nothing(tmp_path: Path, capsys) -> None:
    assert gpu_check.main(["--out", str(tmp_path / "out")]) == 0
    assert "no CUDA device on this machine" in capsys.readouterr().out
    assert not (tmp_path / "out").exists()


def test_on_the_cpu_every_variant_is_measured_and_tabled(tmp_path: Path) -> None:
    out = tmp_path / "out"
    args = ["--device", "cpu", "--profile", "smoke", "--steps", "2", "--data-root", str(tmp_path / "data")]
    assert gpu_check.main([*args, "--models", "EndoVO", "GoogLeNet", "--out", str(out)]) == 0  # ResNet50: slow
    rows = pd.read_csv(out / "results.csv")
    assert len(rows) == 2 * len(gpu_check.VARIANTS)
    assert set(rows["model"]) == {"EndoVO", "GoogLeNet"} and set(rows["variant"]) == set(gpu_check.VARIANTS)
    for _, row in rows.iterrows():
        if row["variant"] == "fp32":
            assert row["status"] == "ok" and row["speedup_vs_fp32"] == 1.0
        if row["status"] == "ok":  # a variant without CPU kernels is a row with its error, never a crash
            assert row["pairs_per_s"] > 0 and row["peak_memory_mib"] > 0
            assert math.isfinite(row["val_loss_t"]) and math.isfinite(row["val_loss_q"])
        else:
            assert row["status"].startswith("error: ")
    text = (out / "results.md").read_text()
    assert "no GPU: a test of the code path" in text and "| EndoVO | bf16 |" in text


def test_a_bad_step_count_is_refused() -> None:
    with pytest.raises(SystemExit) as exc:
        gpu_check.main(["--steps", "0"])
    assert exc.value.code == 2


def test_train_step_under_bf16_autocast_computes_the_float32_loss_to_rounding() -> None:
    from endovo.models.endovo_net import EndoVO
    from endovo.train import train_step

    torch.manual_seed(0)
    batch = {"rgbd": torch.rand(2, 3, 4, 32, 32), "relative_pose": torch.zeros(2, 2, 7)}
    batch["relative_pose"][..., 6] = 1.0
    batch["relative_pose"][..., 2] = 0.001
    losses = {}
    for dtype in (None, torch.bfloat16):
        torch.manual_seed(1)
        model = EndoVO(lstm_hidden=16)
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
        mean = torch.zeros(4)
        losses[dtype] = train_step(
            model, optimizer, batch, mean, 1.0, 1000.0, torch.device("cpu"), autocast_dtype=dtype
        )
    assert losses[torch.bfloat16][0] == pytest.approx(losses[None][0], rel=0.05)
    assert losses[torch.bfloat16] != losses[None]  # the autocast really ran in bf16
