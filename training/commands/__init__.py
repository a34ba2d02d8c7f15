"""The ``shieldgym`` commands, one module each; :mod:`training.cli` parses their arguments."""
