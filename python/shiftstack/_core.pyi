"""Type stubs of the compiled core (crates/shiftstack-py). Use the `shiftstack` API instead.

The filter parameters have no defaults here: the core defines them once (`defaults()`), and
every caller passes them all (`shiftstack.core.params.validate_params`)."""

from typing import Any

import numpy as np
import numpy.typing as npt

WEIGHT_MIN: float
MAX_RADIUS: int
NFOR_MAX_FEATURES: int
BAND_ROWS: int
NFOR_HALO: int
COLOR_MAX: float

class Progress:
    def __init__(self) -> None: ...
    @property
    def done(self) -> int: ...
    @property
    def total(self) -> int: ...

def hammersley(k: int) -> npt.NDArray[np.float64]: ...
def none_offsets(k: int) -> npt.NDArray[np.float64]: ...
def sobol_offsets(
    seed: int, points: list[int], width: int, height: int, first_row: int = 0,
    rows: int | None = None,
) -> npt.NDArray[np.float32]: ...
def tonemap(
    image: npt.NDArray[np.float32], operator: str = "srgb", exposure: float = 1.0
) -> npt.NDArray[np.float32]: ...
def average(
    color: npt.NDArray[np.float32],
    *,
    crops: list[tuple[int, int, int, int]] | None = None,
    first_row: int = 0,
    image_height: int | None = None,
) -> tuple[npt.NDArray[np.float32], int]: ...
def nfor(
    color_a: npt.NDArray[np.float32],
    color_b: npt.NDArray[np.float32],
    color_var: npt.NDArray[np.float32],
    feature_a: npt.NDArray[np.float32],
    feature_b: npt.NDArray[np.float32],
    feature_var: npt.NDArray[np.float32],
    *,
    threads: int = 0,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...
def ensemble(
    half_a: npt.NDArray[np.float32],
    half_b: npt.NDArray[np.float32],
    whole: npt.NDArray[np.float32],
    average_a: npt.NDArray[np.float32],
    average_b: npt.NDArray[np.float32],
    *,
    sigma: float,
    ridge: float,
    threads: int = 0,
    progress: Progress | None = None,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...
def ensemble_blend(
    members: npt.NDArray[np.float32], weights: npt.NDArray[np.float32]
) -> npt.NDArray[np.float32]: ...
def ensemble_defaults() -> dict[str, Any]: ...
def ensemble_halo(sigma: float) -> int: ...
def denoise(
    color: npt.NDArray[np.float32],
    albedo: npt.NDArray[np.float32],
    normal: npt.NDArray[np.float32],
    depth: npt.NDArray[np.float32],
    offsets: npt.NDArray[np.float64],
    *,
    mode: str,
    radius: int,
    sigma: float | None,
    k_tex: float,
    k_col: float,
    z_max: float,
    n_max: float,
    k_s: float,
    tonemap: str,
    exposure: float,
    color_space: str,
    search_radius: int,
    threads: int = 0,
    progress: Progress | None = None,
    kernel: str = "auto",
    strip: tuple[int, int, int, int, float] | None = None,
    keep_frames: bool = True,
    sobol: tuple[int, list[int]] | None = None,
    gpu: bool | None = None,
    crops: list[tuple[int, int, int, int]] | None = None,
) -> dict[str, Any]: ...
def gpu_device(allow_software: bool) -> str: ...
def gpu_adapters() -> list[tuple[str, str, str]]: ...
def halo(mode: str, radius: int, search_radius: int) -> int: ...
def defaults() -> dict[str, Any]: ...
def choices() -> dict[str, list[str]]: ...
def kernels() -> tuple[list[str], str]: ...
def clock_hz(iterations: int = 200_000, rounds: int = 5) -> float | None: ...
def depth_max(depth: npt.NDArray[np.float32]) -> float: ...
def strips(height: int, tile_rows: int, radius: int) -> list[tuple[tuple[int, int], tuple[int, int]]]: ...
