"""The paper's experimental protocol (Experimental Setup, Tables I and II) and the experiments beyond it.

``protocol``: presets, the plan of independent (task, method, seed) runs, collection, training through
``lerobot-train`` and evaluation, each run's JSON in its own folder. ``tables``: Tables I and II, the transfer
table and the plots, built only from those JSON files.
"""
