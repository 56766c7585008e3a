"""particle-lab's human side: the CLI, the headless runner, the benchmark, the Rerun recorder and the panel.

`lab` imports `sim`; `sim` never imports `lab`.
"""
