"""The model, each equation of the thesis stated once (vehicle, motor, transmission, thermal
network, battery, thermal scenario), written for the numpy, CVXPY and CasADi algebras of
``models.algebra`` in the scaled units of ``models.scale``."""
