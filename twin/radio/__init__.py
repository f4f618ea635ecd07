"""Radio: line of sight on the city (Embree and exact shadows), the 73 GHz channel, association."""

from twin.radio.association import Association, associate
from twin.radio.channel import Channel
from twin.radio.los import EPS_M, EmbreeLos, LosEngine, make_los
from twin.radio.shadows import ShadowLos

__all__ = ["EPS_M", "Association", "Channel", "EmbreeLos", "LosEngine", "ShadowLos", "associate", "make_los"]
