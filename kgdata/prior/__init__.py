"""Category knowledge: the knowledge-guided categorical model (KGM) and the deformation
probability matrix (DPM), with a mean-shape baseline beside them (DESIGN.md §4 "prior")."""
