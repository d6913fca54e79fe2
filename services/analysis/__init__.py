"""``legbots analyze``: ledgers and recordings into tables (``tables``, ``trajectory``),
the paper's §6 claims (``claims``), figures (``figures``, matplotlib's one home) and the
HTML report (``report``)."""
