"""Evaluation: the paper's comparison (``evaluation``), the privileged oracle (``oracle``),
rendering (``render``) and plots (``plots``).
"""
