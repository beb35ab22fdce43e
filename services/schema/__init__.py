"""Payloads of every pft topic: one frozen msgspec Struct per payload, one :func:`decode`, one :func:`encode`.

A bad payload raises :class:`PayloadError` naming the field; README "Topics and payloads" is held to the Structs.
"""

from pft.codec import PayloadError

from .base import VERSION, ErrorReply, Message, Reply, ServiceState, Stats, Supervision, decode, encode
from .command import CommandMessage
from .execution import ExecuteReply, ExecuteRequest, ExecutionEvent, Obstacle, OfferMessage
from .learn import (CalibrateReply, CalibrateRequest, LearnPlanReply, LearnPlanRequest, LearnReply, LearnRequest,
                    PlanTrialMessage, ProgressMessage, Votes)
from .library import ChangeNotice, DemosMessage, TaskMessage
from .robot import (EPISODE_COMMANDS, MAX_SEQ, EpisodeMessage, LikelihoodsMessage, PlanMessage, StateMessage,
                    StatusMessage, TubesMessage, decode_state)

PAYLOADS = (StateMessage, StatusMessage, EpisodeMessage, LikelihoodsMessage, TubesMessage, TaskMessage,
            DemosMessage, ChangeNotice, Reply, LearnRequest, LearnReply, ProgressMessage, LearnPlanRequest,
            LearnPlanReply, Stats, ErrorReply, PlanMessage, OfferMessage, ExecuteRequest, ExecuteReply,
            ExecutionEvent, CommandMessage, Supervision, CalibrateRequest, CalibrateReply)
