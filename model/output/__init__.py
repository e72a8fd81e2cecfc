"""The output steps on the network's pose: sensed segments set to what the sensors measure
(sensed), the knees made hinges (hinge), the causal output filter and the forecast's anchor
(smoothing). Entry point: ``sensed.impose_sixd``, which PoseModel._output runs before the hinge
and the filter."""
