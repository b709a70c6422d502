"""Unit conversions. SI inside the code; only the edges speak mph, MPG, gallons, degrees, cc/rev, bar."""
import math

MPH = 0.44704                 # m/s per mph (exact)
KMH = 1.0 / 3.6               # m/s per km/h
US_GAL = 3.785411784e-3       # m^3 per US gallon (exact)
MILE = 1609.344               # m per mile (exact)
RPM = 2.0 * math.pi / 60.0    # rad/s per rpm
DEG = math.pi / 180.0         # rad per degree
BAR = 1.0e5                   # Pa per bar
MPA = 1.0e6                   # Pa per MPa
CC = 1.0e-6                   # m^3 per cm^3
CC_PER_REV = 1.0e-6 / (2.0 * math.pi)   # m^3/rad per cm^3/rev
G0 = 9.80665                  # m/s^2, standard gravity
CST = 1.0e-6                  # m^2/s per centistokes
LB = 0.45359237               # kg per pound (exact)


def mpg_from_fuel(distance_m, fuel_volume_m3):
    """Miles per US gallon from distance and fuel volume."""
    return (distance_m / MILE) / (fuel_volume_m3 / US_GAL)
