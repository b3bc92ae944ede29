"""benchmarks/gpu_report.py without a GPU: parts under limits, partial output, the kernel/HLO
join, the training run's table, refusing to overwrite."""

import json
import sys
import time

import pytest

from benchmarks import gpu_report


def test_parts_report_what_they_printed_even_when_stopped(tmp_path):
    path = tmp_path / "r.md"
    report = gpu_report.Report(path, time.monotonic() + 60, min_part_s=1)
    code = "import time; print('| done |', flush=True); time.sleep(30)"
    out, seconds, ok = report.part("slow", [sys.executable, "-c", code], 2, {}, None)
    assert not ok and "| done |" in out and seconds < 20
    text = path.read_text()
    assert "## slow" in text and "| done |" in text and "stopped at its 2 s limit" in text
    out, _, ok = report.part("quick", [sys.executable, "-c", "print('hi')"], 10, {}, str.upper)
    assert ok and out.strip() == "hi" and "HI" in path.read_text()
    late = gpu_report.Report(path, time.monotonic() + 0.5, min_part_s=1)
    assert late.part("late", [sys.executable, "-c", "1"], 10, {})[2] is False
    assert "skipped" in path.read_text()


def test_table_lines_keep_tables_or_the_finished_settings():
    full = "device: gpu\nnoise\n  train | 1 | x |\n\n| a | b |\n|---|---|\n| 1 | 2 |\n"
    assert gpu_report.table_lines(full) == "device: gpu\n| a | b |\n|---|---|\n| 1 | 2 |"
    cut = "device: gpu\n  train | 1 | x |\n"
    assert gpu_report.table_lines(cut) == "device: gpu\ntrain | 1 | x |"


def test_kernels_joined_with_their_hlo_instructions(tmp_path):
    hlo = (
        "HloModule jit_step\n\nENTRY %main {\n"
        "  %loop_convert_fusion.3 = f32[4096,128,128,6]{3,2,1,0} fusion(%p), kind=kLoop, "
        'calls=%c, metadata={op_name="jit(step)/decoders_image/convert_element_type"}\n}\n'
    )
    (tmp_path / "module_0007.jit_step.sm_9.0_gpu_after_optimizations.txt").write_text(hlo)
    (tmp_path / "module_0009.jit_step.sm_9.0_gpu_after_optimizations.txt").write_text("other")
    summary = (
        "| op | ms | share | calls |\n|---|---|---|---|\n| loop_convert_fusion_3 | 6 | 11 % | 3 |"
    )
    lines = gpu_report.hlo_of_kernels(summary, tmp_path).splitlines()
    assert lines[0].endswith("| HLO |")
    assert "f32[4096,128,128,6]" in lines[2] and "decoders_image/convert_element_type" in lines[2]
    assert "(no optimized jit_step HLO" in gpu_report.hlo_of_kernels(summary, tmp_path / "none")


def test_training_run_table(tmp_path):
    records = [
        {"step": 100, "split": "train", "loss": 1.0, "steps_per_s": 50.0},
        {"step": 100, "split": "val", "loss": 0.5, "all/image_mse": 0.01},
    ]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    table = gpu_report.last_val(tmp_path)
    assert "step 100" in table and "50.0 steps/s" in table and "| all/image_mse | 0.01 |" in table


def test_refuses_to_overwrite_and_unknown_parts(tmp_path):
    (tmp_path / gpu_report.REPORT).write_text("old")
    with pytest.raises(FileExistsError, match="--overwrite"):
        gpu_report.main([f"--out_dir={tmp_path}"])
    with pytest.raises(ValueError, match="unknown"):
        gpu_report.main([f"--out_dir={tmp_path}", "--parts=train,fly"])
    assert (tmp_path / gpu_report.REPORT).read_text() == "old"
