"""The mirror study: a trained model's imagined effects of actions checked against the
simulator's (``execution``), scenarios and observations (``scenarios``), the study
(``study``), template matching (``template_matching``), generalization to unseen action
combinations (``generalization``) and their figures (``figures``). The one part of the library
that imports the simulator (``envs``)."""
