"""The tracking laws the controller runs and ``zentrack compare`` compares: Xu & Yang's and three baselines.

``law.TrackingLaw`` is the interface; ``named.tracking_law`` picks the one a
``[controller] law`` names; ``fleet_law.FleetLaw`` holds a law's state for the
controller's robots.
"""
