"""The experiments: launchers that run grids of training runs, and the reports made from their results folders.

Commands (each ``python experiments/<name>.py --help``): sweep.py and case_study.py run grids, make_datasets.py
makes the offline datasets (all three over common.py); aggregate.py and plot_case_study.py write the reports.

Reports, bottom up: runs.py reads run folders, authors_runs.py the authors' published runs; stats.py holds every
statistic, figures.py what every figure shares; online_report.py, offline_report.py (with score_tables.py and
sweep_figures.py) and authors_tables.py are aggregate.py's reports, case_study_runs.py, case_study_report.py and
case_study_figures.py plot_case_study.py's.
"""
