"""Discrete controllers for the Lorentz-force stage (no MuJoCo here: this code could drive the real stage).

Blocks: ``PlantInverse`` (feedforward and G^-1), ``PID``, ``ForceToCurrent``, ``CurrentToVoltage``,
``ElectronicCoil`` and their composition ``StageController`` (encoder count in, two DAC codes out).
"""
from controllers.daq import DacScale
from controllers.drive_inverse import CurrentToVoltage, ForceToCurrent
from controllers.errors import ConfigError
from controllers.force_constant import ForceConstantTable, shaped_table
from controllers.pid import PID, PIDGains
from controllers.plant_inverse import MassSpringDamper, PlantInverse
from controllers.stage_controller import ControllerSignals, ElectronicCoil, StageController, StageControllerConfig

__all__ = ["ConfigError", "ControllerSignals", "CurrentToVoltage", "DacScale", "ElectronicCoil",
           "ForceConstantTable", "ForceToCurrent", "MassSpringDamper", "PID", "PIDGains", "PlantInverse",
           "StageController", "StageControllerConfig", "shaped_table"]
