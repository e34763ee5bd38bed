"""The paper's tables as plans of jobs: `registry` (which table, where it is
written), `common` (scales, fit/evaluation jobs, rows), one module per group of
tables."""
