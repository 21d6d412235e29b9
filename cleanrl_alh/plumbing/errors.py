"""The two errors a script ends with in one sentence, never a traceback (``command_line.one_sentence_errors``)."""


class ConfigError(ValueError):
    """A flag or input that cannot work: what is wrong and how to fix it."""


class OutputError(RuntimeError):
    """An output that cannot be written (the run folder, a result file, a checkpoint, a model file): its path and
    the cause, in one sentence."""
