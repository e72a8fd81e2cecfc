"""File formats, bpy-free: the ASF/AMC parser (asfamc), a skeleton's unit from its size (units),
and the SVG charts DualPose writes (charts, rootplot)."""
