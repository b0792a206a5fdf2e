"""What one request may cost: every limit a service checks before it does any work.

One place for them all. The message models use them where a JSON Schema can say them
(``maxItems``, ``maximum``: ``protocol/schema/``); the services check the rest, the sizes that
depend on several fields, on a workspace, on a PNG header or on an artefact, before any work,
and answer ``bad_request`` naming the field and the limit. Each limit says what a request at
the limit costs, measured on the 2-core development machine (``benchmarks/timings/bench_load.py``
and the notes below); docs/protocol.md section 4 and docs/hardening.md list them.
"""

from __future__ import annotations

MIB = 1024 * 1024

MAX_ARRAY_BYTES = 64 * MIB
"""bytes of one array in a message (checked from dtype and shape before any copy)"""

MAX_BATCH = 4096
"""poses, states, images or local maps in one request: render, distance, reward, first-person
embedding, teacher ranks and act, student act"""

MAX_TEMPERATURE = 100.0
"""a student's acting temperature at most (StudentActRequest.temperature): above it p^(1/T) is
uniform over the safe actions to float precision"""

MAX_EPISODES = 1024
"""episodes one reset starts or one step moves; test episodes of one evaluation (one reset
starts them all, so that every planner gets the same starts)"""

MIN_FPV_SIZE = 16
MAX_FPV_SIZE = 224
"""side of the first-person images a request may ask the teacher's side to render, pixels (224 is
VGG16's input, the paper's)"""

MAX_STEP_LIMIT = 10_000
"""steps of one simulator episode"""

MAX_IMAGE_BATCH_BYTES = MAX_ARRAY_BYTES
"""N x S x S x 3 bytes of the images of one kind (first-person or local map) that one render,
reset or step answers: the reply must fit a message. At the limit: 4096 first-person images of
64 px, or 445 of 224 px, or 344 local maps of 255 px; about 0.4 s of rendering here (4096 images
of 224 px were 616 MB, 26 s and 5.4 GB before this limit)"""

MAX_COORDINATE_M = 1.0e6
"""|x| and |y| of any pose on the wire, metres (the schema says it; a service also refuses poses
outside its workspace by more than ``POSE_MARGIN_M``)"""

MAX_ABS_PSI_DEG = 36_000.0
"""|psi| of any pose on the wire, degrees (100 turns; poses the simulator answers are in [0, 360))"""

POSE_MARGIN_M = 10.0
"""how far outside its workspace's grid (origin to origin + size) a pose may lie, metres; such a
pose is off the map (unreachable, unsafe). Beyond it the request is refused: 4,096 poses at 1e300
kept the oracle busy 15 s and took 3.3 GB"""

MAX_BEST_ACTION_POSES = 1024
"""poses of one oracle best_action request: its look-ahead and escape search cost about 1.3 ms
per pose here (1024 poses: about 1.3 s)"""

MAX_IMAGE_SIDE = 1024
"""pixels, either side, of an image given to a service: read from the PNG header before any
decoding (a 764 KiB PNG of 16384 x 16384 decodes to 2.5 GB), or from a raw array's shape"""

MAX_FPV_EMBED_PIXELS = 4096 * 64 * 64
"""first-person images x the classifier's input side squared, per embedding request (the images
are resized to the input side first): 4096 images at 64 px, about 4.4 s here with the small
backbone; a VGG16 at 224 px takes 334 images, and is slower per pixel"""

MAX_LMD_EMBED_PIXELS = 512 * 51 * 51
"""local maps x the classifier's input side squared, per embedding request: 512 maps at 51 px,
about 4.5 s here (finding each map's canonical rotation dominates)"""

MAX_TEACHER_PAIRS = 2**25
"""states x teacher centres per teacher request (the nearest-neighbour search compares every
state with every centre): 4096 states against 8192 centres, about 1.7 s here (the trained
teachers hold 2,141 to 4,224 centres)"""

MAX_TEACHER_CENTRES = 1_000_000
"""centres a teacher table file may hold (read from the file's array headers before loading)"""

MAX_EVAL_STEP_LIMIT = 1000
"""steps per test episode of one evaluation (the paper's 50)"""

MAX_EVAL_EPISODE_STEPS = 1024 * 50
"""test episodes x step_limit of one evaluation (1024 episodes of the paper's 50 steps)"""

MAX_TRAJECTORIES = 32
"""episode trajectories one evaluation answers"""

MAX_SEED = 2**63 - 1
"""the largest seed of any message (``ResetRequest``, ``RenderRequest``, ``ScoreRequest`` and its
reply): a signed 64-bit integer, which every msgpack decoder reads as a plain integer. One bound
for every seed field, so that a seed the evaluator takes is one the simulator takes (a
score with seed 2^63 answered ``internal`` when the simulator refused the evaluator's reset)"""

PLANNER_CALL_TIMEOUT_S = 60.0
"""seconds the evaluator waits at most for each answer of a planner on the mesh (one act call of a
batch of at most 256 episodes); a planner past it is ``bad_planner``. Above the teacher's own 30 s
wait for the embedding service, so that a slow embedding's error reaches the evaluator first.
A ``ScoreRequest`` may ask for less (``planner_timeout_s``)"""

MIN_PLANNER_CALL_TIMEOUT_S = 0.1
"""the shortest per-call deadline a ``ScoreRequest`` may ask for, seconds"""

MAX_DATASET_PAGE = 4096
"""distillation samples per page of ``kd/{ws}/dataset``"""

MAX_KD_SAMPLES = 200_000
"""samples a distillation data set file may hold (read from its array headers before loading):
15 times the apartment's 13,645, which load and merge in 0.2 s here; the merge compares each
sample with every merged one, once per version of the file"""

MAX_ARTEFACT_BYTES = 2 * 1024 * MIB
"""bytes of one artefact file a service loads (a VGG16 classifier is about 0.5 GB), checked
before reading it"""

MAX_MODEL_INPUT_SIDE = MAX_IMAGE_SIDE
"""input side, pixels, a classifier artefact's metadata may claim"""

MAX_MODEL_CLASSES = 100_000
"""classes a classifier artefact's metadata may claim"""

MAX_MODEL_WIDTH = 1024
"""channels of the first stage a classifier artefact's metadata may claim"""

MAX_STUDENT_INPUT = 16_384
"""descriptor length a student artefact's metadata may claim (the LMD has 600 to 2,400 classes with the
defaults, protocol.embedding.LMD_CLASSES; room for a finer grid by hand)"""
