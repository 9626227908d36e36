"""The sweep studies of ``make sweep`` (``riskcvar-study``), each over the finished
leave-one-environment-out runs of a sweep directory: recalibrating alpha on a held-out
environment's first labelled samples (``heldout_calibration``), telling held-out samples by the
unfamiliar-terrain score (``unfamiliar_auroc``), and the fallback blend of the learned and
handcrafted maps by that score (``fallback_blend``)."""
