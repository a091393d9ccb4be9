"""Campaigns: every point of a sweep run on worker processes or a Dask cluster, stored for resume.

One module a part, lowest first (each imports only those above it):

- :mod:`~ftclab.studies.campaign.layout`: the campaign directory (campaign.json, points.jsonl, the
  lock), reading it back, finding a campaign by id;
- :mod:`~ftclab.studies.campaign.reporter`: the progress interface (no-ops; the command line draws it);
- :mod:`~ftclab.studies.campaign.workers`: what a worker process loads once and the batch it runs;
- :mod:`~ftclab.studies.campaign.preload`: what the local workers' forkserver imports before forking them;
- :mod:`~ftclab.studies.campaign.backends`: the :class:`~ftclab.studies.campaign.backends.Backend`
  interface, local worker processes and a Dask cluster;
- :mod:`~ftclab.studies.campaign.distributions`: Student's t and Wilcoxon's signed rank (no scipy.stats);
- :mod:`~ftclab.studies.campaign.report`: the table, the paired statistics, summary.md, the plots (on request);
- :mod:`~ftclab.studies.campaign.run`: running a campaign (:func:`~ftclab.studies.campaign.run.run_campaign`).

Nothing is imported here: ``ftclab runs`` reads campaign directories through ``layout`` alone and
must not load the rest.
"""
