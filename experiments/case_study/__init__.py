"""The case study on MultiNormEnv (paper Sec. 2 and 4.2, Figures 3 to 7): its grid (run), what a run's hypothesis
carries (measures), the runs as its reports read them (runs), its tables (report), figures (figures) and their
command (plot), and its account (account)."""
