"""TransDex model library: robot model, simulation, conversion pipeline, corpus, networks, training,
evaluation and Rerun views. Imports ``formats``; never imports the CLI."""

__version__ = "0.1.0"
