"""Checkers proving that the Drake models and the SAPIEN simulation agree."""
