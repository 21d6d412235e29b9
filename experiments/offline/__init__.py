"""The offline study (paper App. C): the datasets made here (make_datasets, the command, over d4rl, train_behaviour,
collect and minari_writer), the offline grid (grid) and its report (report, figures)."""
