"""Radio: line of sight on the city (Embree and exact shadows), the 73 GHz channel, association."""

from twin.radio.association import Association, associate
from twin.radio.channel import Channel
from twin.radio.embree import EmbreeLos
from twin.radio.engines import ENGINES, make_los
from twin.radio.los import EPS_M, LosEngine
from twin.radio.shadows import ShadowLos

__all__ = ["ENGINES", "EPS_M", "Association", "Channel", "EmbreeLos", "LosEngine", "ShadowLos", "associate",
           "make_los"]
