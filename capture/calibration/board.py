"""The ChArUco board a calibration looks for, as OpenCV >= 4.7 builds it.

Board frame (OpenCV's CharucoBoard): origin at the outer corner of the top-left square, x along the
columns, y along the rows, z = x cross y into the board. Corner i of :meth:`Board.corners` has id i,
the id CharucoDetector reports.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from capture.calibration.errors import BoardConfigError

if TYPE_CHECKING:
    import cv2
    import numpy as np


class BoardLike(Protocol):
    """Anything that describes a ChArUco board with these fields (synth.boards.BoardSpec does)."""

    squares: tuple[int, int]
    dictionary: str
    square_length_m: float
    marker_length_m: float
    legacy_pattern: bool


@dataclass(frozen=True)
class Board:
    """A ChArUco board description, checked on construction."""

    squares: tuple[int, int] = (7, 5)
    """Squares along x (columns) and y (rows)."""
    dictionary: str = "DICT_5X5_100"
    """Name of the cv2.aruco predefined dictionary, e.g. DICT_5X5_100."""
    square_length_m: float = 0.04
    """Side of a chessboard square, metres (this sets the scale of the whole calibration)."""
    marker_length_m: float = 0.03
    """Side of an ArUco marker, metres."""
    legacy_pattern: bool = False
    """OpenCV < 4.6 layout; differs from the current one only for an even number of rows."""

    def __post_init__(self) -> None:
        import cv2
        squares = tuple(int(s) for s in self.squares)
        object.__setattr__(self, "squares", squares)
        if len(squares) != 2 or min(squares) < 2:
            raise BoardConfigError(f"board config: squares must be two counts >= 2, got {self.squares}")
        if not self.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, self.dictionary):
            raise BoardConfigError(f"board config: dictionary {self.dictionary!r} is not a cv2.aruco predefined "
                                   f"dictionary (e.g. 'DICT_5X5_100')")
        if not 0.0 < self.marker_length_m < self.square_length_m:
            raise BoardConfigError(f"board config: need 0 < marker_length_m < square_length_m, got "
                                   f"{self.marker_length_m} and {self.square_length_m}")
        markers = squares[0] * squares[1] // 2
        available = self.cv_dictionary().bytesList.shape[0]
        if markers > available:
            raise BoardConfigError(f"board config: {squares[0]}x{squares[1]} squares need {markers} markers but "
                                   f"{self.dictionary} holds {available}")

    @classmethod
    def of(cls, board: BoardLike) -> Board:
        """Copy any BoardLike description into a checked Board."""
        if isinstance(board, Board):
            return board
        try:
            return cls(squares=tuple(board.squares), dictionary=board.dictionary,
                       square_length_m=float(board.square_length_m), marker_length_m=float(board.marker_length_m),
                       legacy_pattern=bool(board.legacy_pattern))
        except AttributeError as error:
            raise BoardConfigError(f"board config: missing field ({error})") from error

    def cv_dictionary(self) -> cv2.aruco.Dictionary:
        import cv2
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    def cv_board(self) -> cv2.aruco.CharucoBoard:
        import cv2
        board = cv2.aruco.CharucoBoard(self.squares, self.square_length_m, self.marker_length_m,
                                       self.cv_dictionary())
        board.setLegacyPattern(self.legacy_pattern)
        return board

    @property
    def n_corners(self) -> int:
        return (self.squares[0] - 1) * (self.squares[1] - 1)

    @property
    def size_m(self) -> tuple[float, float]:
        """Board width (x) and height (y), metres."""
        return self.squares[0] * self.square_length_m, self.squares[1] * self.square_length_m

    def corners(self) -> np.ndarray:
        """Chessboard corners in the board frame, (M,3) float64; row i has id i."""
        import numpy as np
        return np.asarray(self.cv_board().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
