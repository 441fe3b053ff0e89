"""pirl's Hydra configs, installed as the package ``pirl.conf`` (Hydra's ``pkg://pirl.conf``).

The YAML files in this directory are the config groups of ``pirl.train``,
``pirl.evaluate`` and ``pirl.report``; the dataclasses of :mod:`pirl.schema` and of
the flow, agent and baseline modules are their schemas.
"""
