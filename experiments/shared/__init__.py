"""What every study of experiments/ imports: the runner of grids, the reader of run folders, the authors' published
runs, the statistics, the figures' common parts, and what both sweeps (MuJoCo and offline) share. It imports no
study."""
