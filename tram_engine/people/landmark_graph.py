"""BlazePose's landmark model alone, on a crop the caller aligned: the mediapipe wheel's
pose_landmark_full.tflite through a small mediapipe calculator graph (XNNPACK on one thread).

The Tasks API runs this model only behind its face-led detector; a person finder's people (seen
from behind, small, overlapping) need it on their own ROI. Through mediapipe's graph it takes about
21 ms a crop on this machine's CPU, against 37 ms for the same network in PyTorch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .bundle import import_mediapipe, wheel_models

SIZE = 256                          # the model's square input, RGB in [0, 1]
# The model's output tensors, in order: landmarks (39x5), presence, segmentation logits (256x256),
# heatmap (64x64x39, not read), world landmarks (39x3).
LANDMARKS, PRESENCE, SEGMENTATION, WORLD = 0, 1, 2, 4
READ = (LANDMARKS, PRESENCE, SEGMENTATION, WORLD)


@dataclass
class LandmarkOutput:
    landmarks: np.ndarray      # (39,5) x, y (crop pixels), z, visibility logit, presence logit
    world: np.ndarray          # (39,3) metres, hip-centred, in the crop's axes
    segmentation: np.ndarray   # (256,256) person probability
    score: float               # pose presence, 0..1


def _graph_config(model_path: str) -> str:
    outputs = "".join(f'output_stream: "floats_{k}"\n' for k in READ)
    split = " ".join(f'output_stream: "tensor_{k}"' for k in READ)
    ranges = " ".join(f"ranges {{ begin: {k} end: {k + 1} }}" for k in READ)
    to_floats = "".join(f'node {{ calculator: "TensorsToFloatsCalculator" input_stream: "TENSORS:tensor_{k}" '
                        f'output_stream: "FLOATS:floats_{k}" }}\n' for k in READ)
    return f"""
input_stream: "image"
{outputs}
node {{
  calculator: "ImageToTensorCalculator"
  input_stream: "IMAGE:image"
  output_stream: "TENSORS:input_tensors"
  options {{ [mediapipe.ImageToTensorCalculatorOptions.ext] {{
    output_tensor_width: {SIZE} output_tensor_height: {SIZE} keep_aspect_ratio: false
    output_tensor_float_range {{ min: 0.0 max: 1.0 }} }} }}
}}
node {{
  calculator: "InferenceCalculator"
  input_stream: "TENSORS:input_tensors"
  output_stream: "TENSORS:output_tensors"
  options {{ [mediapipe.InferenceCalculatorOptions.ext] {{
    model_path: "{model_path}" delegate {{ xnnpack {{ num_threads: 1 }} }} }} }}
}}
node {{
  calculator: "SplitTensorVectorCalculator"
  input_stream: "output_tensors"
  {split}
  options {{ [mediapipe.SplitVectorCalculatorOptions.ext] {{ {ranges} }} }}
}}
{to_floats}"""


class BlazePoseLandmarkGraph:
    """Callable: a (256,256,3) uint8 RGB crop -> LandmarkOutput. Calls run one at a time, in order."""

    def __init__(self):
        mp = import_mediapipe()
        from mediapipe.python import packet_creator, packet_getter
        from mediapipe.python._framework_bindings import calculator_graph

        self._mp, self._create, self._floats = mp, packet_creator, packet_getter.get_float_list
        _, model = wheel_models()
        try:
            self._graph = calculator_graph.CalculatorGraph(graph_config=_graph_config(str(model)))
        except (RuntimeError, ValueError) as exc:
            raise RuntimeError(f"mediapipe {getattr(mp, '__version__', '?')} cannot build BlazePose's landmark "
                               f"graph ({exc}); the lite people backend needs mediapipe 0.10.21 "
                               "(scripts/setup.sh installs it)") from exc
        self._got: dict[int, np.ndarray] = {}
        for k in READ:
            self._graph.observe_output_stream(f"floats_{k}", self._receiver(k))
        self._graph.start_run()
        self._timestamp = 0

    def _receiver(self, k: int):
        def receive(_stream, packet):
            self._got[k] = np.asarray(self._floats(packet), dtype=np.float32)
        return receive

    def __call__(self, crop: np.ndarray) -> LandmarkOutput:
        if crop.shape != (SIZE, SIZE, 3) or crop.dtype != np.uint8:
            raise ValueError(f"the landmark model takes a {SIZE}x{SIZE} RGB uint8 crop, not {crop.shape} {crop.dtype}")
        self._got.clear()
        image = self._create.create_image_frame(image_format=self._mp.ImageFormat.SRGB, data=np.ascontiguousarray(crop))
        self._graph.add_packet_to_input_stream("image", image.at(self._timestamp))
        self._timestamp += 1
        self._graph.wait_until_idle()
        got = self._got
        logits = got[SEGMENTATION].reshape(SIZE, SIZE).astype(np.float64)
        return LandmarkOutput(landmarks=got[LANDMARKS].reshape(39, 5).astype(np.float64),
                              world=got[WORLD].reshape(39, 3).astype(np.float64),
                              segmentation=(0.5 * (1.0 + np.tanh(0.5 * logits))).astype(np.float32),
                              score=float(got[PRESENCE][0]))

    def close(self) -> None:
        self._graph.close()
