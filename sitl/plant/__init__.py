"""Physics plant of the caged HyTAQ: aerial and terrestrial modes, the
switching between them, propulsion, battery, surfaces and wind.

    from sitl.plant import PlantModel, Plant, PlantState
    plant = Plant(PlantModel.load(), crr=0.015)
    state = plant.step((1500, 1500, 1500, 1500), 1.0 / 400)
"""

from .model import PlantModel
from .plant import Plant
from .state import PlantState

__all__ = ["Plant", "PlantModel", "PlantState"]
