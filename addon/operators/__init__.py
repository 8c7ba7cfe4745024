"""The add-on's operators, one module per task. Each module defines `classes`; the drop
test module also draws its own panel section (`draw_panel`)."""
from . import check, droptest, fit, morph, reconstruct, reconstruct_image, select, simulation_ready, smooth

modules = (check, select, reconstruct, reconstruct_image, fit, smooth, morph, droptest, simulation_ready)

classes = tuple(cls for module in modules for cls in module.classes)
