"""The shipped configs, installed with the package as ``shieldgym_configs``: ``thesis/`` (the experiments of
``shieldgym reproduce``), ``train/`` and ``verify/`` (named on the command line by their file stem)."""
