"""Category knowledge: the knowledge-guided categorical model (KGM) and the deformation
probability matrix (DPM), with a mean-shape baseline beside them (the methods:
:mod:`kgdata.prior.kgm` and :mod:`kgdata.prior.dpm`)."""
