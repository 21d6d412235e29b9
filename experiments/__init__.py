"""The experiments: launchers that run grids of training runs, and the reports made from their results folders, one
subpackage per study over what they share.

Commands (each ``python -m experiments.<module> --help``, from the repository root): case_study.run and sweep run
grids (sweep: the MuJoCo grid and the offline grid), offline.make_datasets makes the offline datasets, all three
over shared.runner; case_study.plot, case_study.account, aggregate, mujoco.family_h and overview write the reports;
compare_reruns checks runs made again.

- shared: what every study imports (the runner, the reader of run folders, the authors' published runs, every
  statistic, what every figure shares, the writer of every report file, the table of where runs came from, the
  learning curves and score tables of both sweep reports, the ablations and flags of both sweep grids); it imports
  no study.
- case_study, mujoco, offline: one study each (its grid, its report); each imports shared, none another study.
- The modules at the top span studies: sweep (the MuJoCo and offline grids' launcher), aggregate (either sweep's
  report, or the authors' page), authors_tables (that page, from both sweep reports' tables), overview (the README's
  figure: MuJoCo and case study) and compare_reruns (case-study and sweep runs).
"""
