"""The normalize stage: raw category meshes into normalised models in the NOCS frame
(``instance`` one instance: load, repair, units, orientation against the templates of
:mod:`kgdata.shapes`, NOCS normalisation, samples; ``stage`` the entry point). The format of
its output is documented in :mod:`kgdata.io.models`."""
