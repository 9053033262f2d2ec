"""What every training run does around an agent's loop: ``run.TrainingRun`` and ``run.RunArgs`` (the flags every
run shares), their validation, the per-task defaults (``presets``), evaluation, checkpoints, run records and their
lock, provenance, progress, the budget, stopping on a signal and the overlap of env steps with updates.

Kept import-light: the leaderboard reads ``records`` without loading torch.
"""
