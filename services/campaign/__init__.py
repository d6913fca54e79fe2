"""Run orchestration: what ``legbots submit`` does between parsing its options and printing.

A run goes through two phases:

1. :func:`services.campaign.prepare.prepare` (no Ray): load the robot and bind the
   experiment to it, restart or check the ledger of a resumed run (its chain, its robot
   file), and answer a finished run from its ledger alone;
2. :func:`services.campaign.execute.execute`: connect to Ray (embedded or the job's),
   open the live stream, start the evaluator pool and drive the run's coordinator to
   its end, or to a resumable stop on Ctrl-C.

Everything the user sees goes through a :class:`~services.campaign.prepare.Reporter`
(plain lines and each run's progress); the CLI supplies one that prints to the
terminal, and nothing here prints itself. ``prepare`` imports no Ray, so that
``legbots validate`` can share its checks.
"""
