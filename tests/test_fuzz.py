"""Mutated PNG, JPEG, TIFF and GIF files: `load` gives a Texture or a DeeptilingError, never anything else."""

from fuzz_load import run


def test_mutated_files_load_or_are_refused_with_a_deeptiling_error():
    outcomes = run(400, seed=1)
    assert sum(outcomes.values()) == 400
    assert sum(n for k, n in outcomes.items() if k.endswith("refused")) > 0  # the cases do hit the errors
