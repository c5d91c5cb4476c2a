"""cts_eval: a randomized benchmark of CTS against the methods a user would pick instead (issue 11).

``cases`` generates reproducible WAM cases from a seed, ``methods`` names what runs on them, ``runner`` runs every
case x method in parallel and resumably, ``report`` turns the records into a table, a summary and plots.
``pink_barrier`` is the pink QP baseline (the eval extra) and ``oracle`` the WAM's feasibility oracle.
"""
