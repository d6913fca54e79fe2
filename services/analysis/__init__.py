"""``legbots analyze``: ledgers and recordings into tables (``tables``, ``trajectory``),
the paper's §6 claims (``claims``), figures (``figures``, matplotlib's one home) and the
HTML report (``report``); where a run's evaluation time went (``timing``, which
``legbots status`` shows)."""
