"""Model and checkpoint files are read without running code from them."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from shapecorr.training.loop import TrainedModel, load_checkpoint  # noqa: E402


class _Planted:
    """An object whose unpickling opens (creates) a file: what a hostile model file does
    with ``os.system`` instead."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_model_file_that_would_run_code_is_refused_and_runs_nothing(tmp_path):
    marker = tmp_path / "ran"
    evil = tmp_path / "evil.pt"
    torch.save({"version": 1, "model": _Planted(str(marker))}, evil)
    with pytest.raises(ValueError, match="is not a shapecorr model file"):
        TrainedModel.load(evil, "cpu")
    with pytest.raises(ValueError, match="is not a shapecorr model file"):
        load_checkpoint(evil)
    assert not marker.exists()


@pytest.mark.parametrize(
    "content", [b"not a model\n", b"", b"PK\x03\x04truncated zip"], ids=["text", "empty", "zip"]
)
def test_a_file_that_is_not_a_model_gets_one_line_naming_it(tmp_path, content):
    path = tmp_path / "model.pt"
    path.write_bytes(content)
    with pytest.raises(ValueError) as e:
        TrainedModel.load(path, "cpu")
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_a_torch_file_of_another_program_is_not_taken_for_a_model(tmp_path):
    path = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, path)
    with pytest.raises(ValueError, match="not a shapecorr model"):
        TrainedModel.load(path, "cpu")
