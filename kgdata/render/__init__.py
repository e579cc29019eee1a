"""The render stage: CAMERA-style composite RGB-D scenes in the NOCS on-disk format.

``background`` loads real RGB-D frames and finds the table; ``placement`` puts objects on it;
``renderer`` runs the pyrender passes; ``composite`` and ``noise`` make the frame; ``frame``
renders one frame; ``sheet`` draws the contact sheet; ``pool`` holds the models, backgrounds
and per-process caches the scenes draw from; ``scene`` renders one scene (a batch unit,
resumed frame by frame); ``report`` builds the report; ``stage`` is the entry point. The frame
format is documented in :mod:`kgdata.io.nocs`.
"""

from kgdata.stages import RENDER

#: The stage's name: in every generator key (``unit_rng(seed, STAGE, ...)``) and the report.
STAGE = RENDER.name
