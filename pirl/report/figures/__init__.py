r"""The paper's figures, one module each, for ``python -m pirl.report``.

Each ``make_<name>(out_dir, *, quick, ...)`` writes ``out_dir/<name>.png`` and returns
a :class:`~pirl.report.figures.common.Figure` whose caption says what the figure shows
and how it compares with the paper, with the measured numbers. A figure is a function
of the flows alone (:mod:`~.s_dist`, :mod:`~.return_val`, :mod:`~.abc`) or of
documented run outputs: ``eval.json`` and ``curve.csv`` (:mod:`~.sep`), or
``resolved_config.yaml`` and ``checkpoint.pt`` of a trained job, whose policies it
evaluates (:mod:`~.returns`, :mod:`~.short`, :mod:`~.pen_n_sep`, through
:mod:`pirl.report.runs`).

What a figure simulates is cached under ``out_dir/data/`` (``<name>.npz``, or shared
files: ``lyapunov-*.npz`` for the finite-time Lyapunov exponents, ``rollouts/*.npz``
for the recorded episodes of a policy) with the key of the inputs it came from
(:mod:`pirl.report.cache`), so a second call with the same inputs recomputes nothing;
the PNG is redrawn from the data. ``quick=True`` shrinks every sample
(:data:`~pirl.report.figures.common.QUICK`) so that each figure takes seconds.

Returns are the paper's Table II metric, the undiscounted sum of the step rewards
:math:`G = \sum_k r_k` (each step's cost discounted within the step), unless a
caption says otherwise.
"""
