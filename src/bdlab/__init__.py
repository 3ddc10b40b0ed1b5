"""bdlab: a notebook-first teaching and ablation kit for BD-aware PGA-MAP-Elites.

Importing bdlab registers its tasks as gymnasium ids (``bdlab/QDWalker2D-v0``,
``bdlab/QDAnt-v0``, ``bdlab/QDDeterministicAntOmni-v0``, ``bdlab/PointOmni-v0``).
"""

from bdlab.tasks import register_gym_ids

__version__ = "0.1.0"

register_gym_ids()
