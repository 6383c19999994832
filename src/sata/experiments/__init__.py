"""The paper's experimental protocol (Experimental Setup, Tables I and II) and the experiments beyond it.

``plan``: presets, ``BenchmarkConfig`` and the plan of independent (task, method, seed) runs. ``steps``: one
run's steps (collect, train through ``lerobot-train`` or ``accelerate launch``, evaluate), each run's JSON in its
own folder. ``executors``: what runs those steps (``local``, ``ray``). ``protocol``: ties them together.
``tables``: Tables I and II, the transfer table and the plots, built only from those JSON files.
"""
