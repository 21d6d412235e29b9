"""The run plumbing the agent scripts share, one concern a module, as CleanRL keeps its buffers and evals in
cleanrl_utils. Calls point one way: scripts -> these modules -> the plug-in (alh_wrappers); nothing here calls back
into a script, and nothing here knows the updates of TD3, DDPG or SAC.

* ``errors``: ConfigError and OutputError, the two one-sentence errors;
* ``rules`` and ``checks``: the flags' rules and checks; ``command_line``: the parse (--resume PATH alone) and the
  error exit;
* ``env_ids``: environment ids, spaces and --bias-scheme (MultiNormEnv's own scheme);
* ``obs_maps``: --scale-bounded-obs, --normalize-obs, --hypothesis-input-scale and a run's ``Inputs``;
* ``replay_buffer``: the online scripts' buffer;
* ``files``: atomic writes and the stopped-run record's name; ``eval_csv``: eval.csv, written and read;
* ``checkpoints``: checkpoints, weights, RNG states, env snapshots, resuming an online run;
* ``hypotheses``: the ALH flags every script shares and the hypothesis source they name, B_mini;
* ``evaluation``: evaluation episodes, value readers;
* ``model_files``: the one loader of model files (--evaluate-model's and the experiments'), their layout;
* ``eval_outputs``: eval_states.npz, value_curves.npz and the last evaluation's h';
* ``run``: a run's folder, writer, progress, loss guard, eval.csv, checkpoints and model file;
* ``run_args``: RunArgs, the flags every script shares (seeding, device, tracking, logging, checkpoints), and the
  online scripts' OnlineRunArgs;
* ``minari_datasets``: the offline script's datasets.
"""
