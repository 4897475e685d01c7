"""Seeing a run: the study figures (`plots`, `plant_figures`), the robot's own visual geometry
as MJCF (`visuals`), offscreen renders (`render`), videos (`video`) and the live viewer
(`viewer`)."""
