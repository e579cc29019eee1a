"""The render stage: CAMERA-style composite RGB-D scenes in the NOCS on-disk format.

``background`` loads real RGB-D frames and finds the table; ``placement`` puts objects on it;
``renderer`` runs the pyrender passes; ``composite`` and ``noise`` make the frame; ``sheet``
draws the contact sheet; ``scene`` orchestrates scenes as batch units. The frame format is
documented in :mod:`kgdata.io.nocs`.
"""
