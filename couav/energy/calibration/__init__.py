"""Calibrating the flight model to measured flights: the physical effects it can switch on
(``effects``), the re-simulation of a record's commanded path (``resim``), and the fits of effect
parameters to measured power, voltage and flying time (``fitting``)."""
