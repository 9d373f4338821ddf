"""LSE-D / LSE-C (Prajwal et al., Wav2Lip): SyncNet's audio-visual distance and confidence of a rendered
talking head, measured as joonson/syncnet_python's `SyncNetInstance.evaluate` measures them.

The protocol, theirs:
- video at 25 fps (their pipeline re-encodes with `ffmpeg -r 25`: here the nearest source frame of each
  25 fps instant), each frame a 224 x 224 face crop in BGR, values 0-255;
- audio at 16 kHz as 16-bit PCM values, 13 MFCCs per 10 ms as python_speech_features computes them by
  default (25 ms rectangular windows, pre-emphasis 0.97, 26 mel filters, 512-point FFT, lifter 22, c0
  replaced by the log frame energy);
- windows of 5 frames (0.2 s) against 20 MFCC rows starting at 4 x the frame, for the first
  min(frames, samples / 640) - 5 frames;
- per video window the L2 distance to the audio windows shifted by -15 ... +15 frames (zero embeddings
  beyond the ends), averaged over windows: LSE-D is the smallest mean distance, LSE-C the median of the
  31 means minus the smallest, the offset 15 minus the index of the smallest (their sign: negative when
  the audio lags the video).

The face crop, theirs and ours: syncnet_python finds the face with the S3FD detector, tracks it, smooths
centre and size with a 13-frame median filter, and cuts a square of side 2s(1 + 0.4) (s: half the larger
side of the box), centred on the box horizontally, from s above the box centre to s(1 + 0.8) below it, the
frame padded with grey 110 where the square leaves it. We render the animation ourselves, so the face box
is known: the caller projects the mesh's face region with the camera it rendered with (`face_boxes`). Where
we differ: no detector (the projected box is exact where a detector's is noisy), and the median filter
replicates the edge frames instead of padding with zeros (scipy.signal.medfilt's zeros shrink the first and
last six boxes, an artefact of theirs, not part of the measure); and the crops are taken from the rendered
frames directly, without their JPEG and XVID re-encoding between detection, cropping and scoring.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from training.speech.animate import View
from training.speech.syncnet import SyncNet

FPS = 25.0
"""SyncNet's video rate (frames per second)."""
RATE = 16_000
"""SyncNet's audio rate (Hz)."""
CROP = 224
"""Side of the face crop the lip tower reads (pixels)."""
CROP_SCALE = 0.4
"""syncnet_python's --crop_scale: the crop is the face box grown by this much."""
PAD_GREY = 110
"""Value of the padding where the crop leaves the frame (syncnet_python's)."""
SMOOTH = 13
"""Frames of the median filter over box centre and size."""
WINDOW = 5
"""Video frames per SyncNet window (0.2 s); the audio window is 4 x as many MFCC rows."""
MFCC_PER_FRAME = 4
VSHIFT = 15
"""Offsets searched each way (video frames; syncnet_python's --vshift default)."""
BATCH = 20
"""Windows per forward pass (syncnet_python's --batch_size)."""


@dataclass(frozen=True)
class SyncScore:
    """What syncnet_python's evaluate reports for one clip."""

    lse_d: float
    """Smallest mean embedding distance over the offsets searched (lower: better synchronised)."""
    lse_c: float
    """Median of the mean distances minus the smallest (higher: more confident sync)."""
    offset_frames: int
    """VSHIFT minus the index of the smallest mean distance (25 fps frames)."""
    windows: int
    """5-frame windows the means are taken over."""


def mfcc(samples: np.ndarray, rate: int = RATE) -> np.ndarray:
    """(N, 13) python_speech_features.mfcc(samples, rate) with its defaults, one row per 10 ms."""
    from scipy.fft import dct, rfft

    win, step, nfft, nfilt = int(round(0.025 * rate)), int(round(0.01 * rate)), 512, 26
    x = np.asarray(samples, np.float64)
    x = np.append(x[:1], x[1:] - 0.97 * x[:-1])
    n = 1 if len(x) <= win else 1 + int(np.ceil((len(x) - win) / step))
    x = np.concatenate([x, np.zeros((n - 1) * step + win - len(x))])
    frames = np.lib.stride_tricks.sliding_window_view(x, win)[::step][:n]
    power = np.abs(rfft(frames, nfft)) ** 2 / nfft
    eps = np.finfo(float).eps
    energy = np.where(power.sum(1) == 0, eps, power.sum(1))
    feat = power @ _mel_filters(nfilt, nfft, rate).T
    feat = np.log(np.where(feat == 0, eps, feat))
    ceps = dct(feat, type=2, axis=1, norm="ortho")[:, :13]
    ceps *= 1 + 11.0 * np.sin(np.pi * np.arange(13) / 22)
    ceps[:, 0] = np.log(energy)
    return ceps


def _mel_filters(nfilt: int, nfft: int, rate: int) -> np.ndarray:
    """python_speech_features' triangular filters: edges on FFT bins floor((nfft + 1) f / rate)."""
    mel = np.linspace(0, 2595 * np.log10(1 + rate / 2 / 700), nfilt + 2)
    bins = np.floor((nfft + 1) * 700 * (10 ** (mel / 2595) - 1) / rate).astype(int)
    bank = np.zeros((nfilt, nfft // 2 + 1))
    for j in range(nfilt):
        lo, mid, hi = bins[j:j + 3]
        bank[j, lo:mid] = (np.arange(lo, mid) - lo) / (mid - lo)
        bank[j, mid:hi] = (hi - np.arange(mid, hi)) / (hi - mid)
    return bank


def resample_frames(n_frames: int, fps: float) -> np.ndarray:
    """Indices of the source frames shown at each 25 fps instant (nearest frame, as `ffmpeg -r 25`)."""
    n_out = int(round(n_frames * FPS / fps))
    return np.minimum(np.floor(np.arange(n_out) * fps / FPS + 0.5).astype(int), n_frames - 1)


def face_boxes(points_2d: np.ndarray) -> np.ndarray:
    """(T, 4) x0, y0, x1, y1 pixel boxes of (T, P, 2) projected face-region points."""
    return np.concatenate([points_2d.min(1), points_2d.max(1)], axis=1)


def project_boxes(vertices: np.ndarray, ids: np.ndarray, view: View) -> np.ndarray:
    """(T, 4) face boxes: the face region `ids` of (T, V, 3) vertices projected through the view the clip was
    rendered with (the detector's stand-in)."""
    from gsdata.geometry.lens import project_camera_points

    return face_boxes(np.stack([project_camera_points(v[ids] @ view.R[i].T + view.t[i], view.K, np.zeros(5))
                                for i, v in enumerate(vertices)]))


def face_crops(frames: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(T, 224, 224, 3) uint8 crops of (T, H, W, 3) frames around (T, 4) face boxes, cut as syncnet_python's
    crop_video cuts them (channel order kept)."""
    import cv2
    from scipy.ndimage import median_filter

    size = np.maximum(boxes[:, 3] - boxes[:, 1], boxes[:, 2] - boxes[:, 0]) / 2
    cy, cx = (boxes[:, 1] + boxes[:, 3]) / 2, (boxes[:, 0] + boxes[:, 2]) / 2
    size, cy, cx = (median_filter(v, size=SMOOTH, mode="nearest") for v in (size, cy, cx))
    out = np.empty((len(frames), CROP, CROP, 3), np.uint8)
    for i, img in enumerate(frames):
        bs = float(size[i])
        pad = int(bs * (1 + 2 * CROP_SCALE))
        padded = np.pad(img, ((pad, pad), (pad, pad), (0, 0)), constant_values=PAD_GREY)
        my, mx = cy[i] + pad, cx[i] + pad
        face = padded[int(my - bs):int(my + bs * (1 + 2 * CROP_SCALE)),
                      int(mx - bs * (1 + CROP_SCALE)):int(mx + bs * (1 + CROP_SCALE))]
        if face.size == 0:
            raise ValueError(f"frame {i}: face box {boxes[i].tolist()} leaves nothing to crop")
        out[i] = cv2.resize(np.ascontiguousarray(face), (CROP, CROP))
    return out


def sync_score(video: torch.Tensor, audio: torch.Tensor, vshift: int = VSHIFT) -> SyncScore:
    """LSE-D / LSE-C / offset from (N, D) video and audio window embeddings (syncnet_python's calc_pdist
    and the statistics evaluate takes of it)."""
    if len(video) != len(audio) or len(video) == 0:
        raise ValueError(f"sync score: {len(video)} video and {len(audio)} audio windows (need as many, >= 1)")
    padded = torch.nn.functional.pad(audio, (0, 0, vshift, vshift))
    span = 2 * vshift + 1
    dists = torch.stack([torch.nn.functional.pairwise_distance(video[[i]].expand(span, -1), padded[i:i + span])
                         for i in range(len(video))])
    mean = dists.mean(0)
    best, index = torch.min(mean, 0)
    return SyncScore(float(best), float(torch.median(mean) - best), int(vshift - index), len(video))


def embeddings(net: SyncNet, crops: np.ndarray, mfccs: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, 1024) video and audio embeddings of every window: crops (T, 224, 224, 3) BGR uint8 at 25 fps,
    mfccs (M, 13) at 100 Hz."""
    n = min(len(crops), (len(mfccs) + 1) // MFCC_PER_FRAME) - WINDOW
    if n < 1:
        raise ValueError(f"lip sync: {len(crops)} frames at 25 fps is too short for a {WINDOW}-frame window "
                         f"and its {VSHIFT}-frame offsets")
    video = torch.from_numpy(crops).permute(3, 0, 1, 2).float()
    cc = torch.from_numpy(mfccs.T.astype(np.float32))
    vid, aud = [], []
    with torch.no_grad():
        for s in range(0, n, BATCH):
            idx = range(s, min(n, s + BATCH))
            vid.append(net.video_embedding(torch.stack([video[:, i:i + WINDOW] for i in idx])))
            aud.append(net.audio_embedding(torch.stack([cc[None, :, MFCC_PER_FRAME * i:MFCC_PER_FRAME * (i + WINDOW)]
                                                        for i in idx])))
    return torch.cat(vid), torch.cat(aud)


def score_clip(net: SyncNet, frames: np.ndarray, boxes: np.ndarray, fps: float, audio: np.ndarray,
               rate: int = RATE) -> SyncScore:
    """LSE-D / LSE-C / offset of a rendered clip: (T, H, W, 3) RGB uint8 frames at `fps` with their (T, 4)
    face boxes, and its mono float audio (-1..1) at `rate` (resampled to 16 kHz)."""
    from gsdata.media.wav import resample

    if len(frames) != len(boxes):
        raise ValueError(f"lip sync: {len(frames)} frames but {len(boxes)} face boxes")
    keep = resample_frames(len(frames), fps)
    crops = face_crops(frames[keep], boxes[keep])[..., ::-1]
    wave = resample(np.asarray(audio, np.float32), rate, RATE) if rate != RATE else np.asarray(audio, np.float32)
    pcm = np.clip(np.round(wave * 32768.0), -32768, 32767)
    # their frame count: min(video frames, whole 640-sample (1/25 s) audio frames)
    n = min(len(crops), len(pcm) // (RATE // int(FPS)))
    return sync_score(*embeddings(net, np.ascontiguousarray(crops[:n]), mfcc(pcm)))
