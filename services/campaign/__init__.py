"""Run orchestration: what ``legbots submit`` does between parsing its options and printing.

A run goes through two phases:

1. :func:`services.campaign.prepare.prepare` (no Ray): load the robot and bind the
   experiment to it, restart or check the ledger of a resumed run (its chain, its robot
   file), and answer a finished run from its ledger alone;
2. :func:`services.campaign.execute.execute`: connect to Ray once (embedded or the
   job's), open each run's live stream, start one evaluator pool and drive every run's
   coordinator on it at once (:mod:`services.campaign.scheduler`: a fair share of the
   workers), to their ends, or to a resumable stop of all on Ctrl-C.
   :func:`services.campaign.execute.submit_local` does both for the runs of a file.

The runs of a campaign file carry the campaign in their ledgers' ``run`` records
(:func:`services.campaign.prepare.campaign_of`), for ``legbots runs`` to group them.
A run not begun can start from a finished run of the same experiment with a smaller
budget (``--continue``, :mod:`services.campaign.extend`).

Everything the user sees goes through a :class:`~services.campaign.prepare.Reporter`
(plain lines and each run's progress); the CLI supplies one that prints to the
terminal, and nothing here prints itself. ``checks`` imports neither Ray nor the
optimizer, so that ``legbots validate`` shares it and stays quick.
"""
