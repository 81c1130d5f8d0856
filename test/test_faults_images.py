"""Image messages that are decompression bombs or the wrong size (issue 12, class 3).

The size of a compressed image is read from its header and checked against the camera and a
hard pixel limit before OpenCV decodes anything; every refusal is an
:class:`ImageMessageError` (an ``ImageError`` and a ``BagError``), never a ``cv2.error``.
"""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest

from ltmap_ros.bag import messages as M
from ltmap_ros.bag.reader import RawMessage
from ltmap_ros.core.errors import BagError, ImageError, ImageMessageError


def png_chunk(kind: bytes, payload: bytes) -> bytes:
    return (struct.pack('>I', len(payload)) + kind + payload
            + struct.pack('>I', zlib.crc32(kind + payload) & 0xFFFFFFFF))


def png_bomb(width: int, height: int) -> bytes:
    """Return a valid 8-bit grey PNG of ``width`` x ``height`` black pixels (a few KB per Mpx)."""
    compressor = zlib.compressobj(9)
    row = b'\0' * (width + 1)  # filter byte 0, then the pixels
    idat = b''.join(compressor.compress(row) for _ in range(height)) + compressor.flush()
    return (b'\x89PNG\r\n\x1a\n'
            + png_chunk(b'IHDR', struct.pack('>IIBBBBB', width, height, 8, 0, 0, 0, 0))
            + png_chunk(b'IDAT', idat) + png_chunk(b'IEND', b''))


def png_claiming(width: int, height: int) -> bytes:
    """Return a small real PNG whose IHDR (CRC fixed) claims ``width`` x ``height``."""
    ok, encoded = cv2.imencode('.png', np.zeros((8, 8), np.uint8))
    data = bytearray(encoded.tobytes())
    data[8:33] = png_chunk(b'IHDR', struct.pack('>II', width, height) + bytes(data[24:29]))
    return bytes(data)


def jpeg_claiming(width: int, height: int) -> bytes:
    ok, encoded = cv2.imencode('.jpg', np.full((48, 64), 128, np.uint8))
    data = bytearray(encoded.tobytes())
    at = data.index(b'\xff\xc0')
    data[at + 5:at + 9] = struct.pack('>HH', height, width)
    return bytes(data)


def compressed(data: bytes, fmt: str = 'mono8; png compressed mono8') -> object:
    return M.typestore().types[M.COMPRESSED_IMAGE](
        header=M._header(0, 'camera'), format=fmt, data=np.frombuffer(data, np.uint8).copy())


@pytest.fixture
def decodes(monkeypatch) -> list[int]:
    """Record every cv2.imdecode call (the refusals below must come before any)."""
    calls: list[int] = []
    real = cv2.imdecode

    def spy(buffer, flags):
        calls.append(len(buffer))
        return real(buffer, flags)

    monkeypatch.setattr(cv2, 'imdecode', spy)
    return calls


def refused(message: object, match: str, **kwargs) -> ImageMessageError:
    with pytest.raises(ImageMessageError, match=match) as info:
        M.image_from_message(message, **kwargs)
    assert isinstance(info.value, ImageError) and isinstance(info.value, BagError)
    return info.value


# ----------------------------------------------------------------------------- compressed

def test_a_png_bomb_over_the_pixel_limit_is_refused_before_decoding(decodes) -> None:
    data = png_bomb(9000, 9000)  # 81 Mpx of black in about 80 KB
    assert len(data) < 200_000
    refused(compressed(data), '9000x9000 = 81000000 px is over the limit of 67108864 px')
    assert decodes == []


def test_a_header_claiming_gigapixels_is_refused_not_a_cv2_error(decodes) -> None:
    refused(compressed(png_claiming(40000, 40000)), '40000x40000')
    refused(compressed(jpeg_claiming(65000, 65000), 'jpeg'), '65000x65000')
    assert decodes == []


@pytest.mark.parametrize('encode', ['png', 'jpeg'])
def test_an_image_not_of_the_camera_size_is_refused_before_decoding(decodes, encode) -> None:
    image = np.random.default_rng(1).integers(0, 256, (48, 64), dtype=np.uint8)
    message = M.compressed_image_message(image, 0, fmt=encode)
    error = refused(message, 'is 64x48 px but the camera is 640x480 px',
                    expected_size=(640, 480))
    assert encode in str(error)
    assert decodes == []
    gray = M.image_from_message(message, expected_size=(64, 48))
    assert gray.shape == (48, 64) and len(decodes) == 1
    if encode == 'png':
        np.testing.assert_array_equal(gray, image)


def test_a_tighter_pixel_limit_is_kept(decodes) -> None:
    message = M.compressed_image_message(np.zeros((48, 64), np.uint8), 0)
    refused(message, 'over the limit of 3000 px', max_pixels=3000)
    assert M.image_from_message(message, max_pixels=64 * 48).shape == (48, 64)


@pytest.mark.parametrize('extension, kind', [
    ('.png', 'png'), ('.jpg', 'jpeg'), ('.tiff', 'tiff'), ('.webp', 'webp'), ('.bmp', 'bmp'),
    ('.pgm', 'pnm'),
])
def test_the_header_gives_the_size_that_opencv_decodes(extension, kind) -> None:
    image = np.random.default_rng(2).integers(0, 256, (23, 37), dtype=np.uint8)
    ok, encoded = cv2.imencode(extension, image)
    assert ok
    data = encoded.tobytes()
    assert M.compressed_image_size(data) == (kind, 37, 23)
    assert M.image_from_message(compressed(data, kind), expected_size=(37, 23)).shape == (23, 37)
    if kind == 'webp':  # lossless WebP (VP8L) as well as lossy (VP8)
        ok, lossless = cv2.imencode('.webp', image, [cv2.IMWRITE_WEBP_QUALITY, 101])
        assert M.compressed_image_size(lossless.tobytes()) == ('webp', 37, 23)


def test_a_jpeg_frame_header_after_large_metadata_segments_is_found(decodes) -> None:
    ok, encoded = cv2.imencode('.jpg', np.full((48, 64), 90, np.uint8))
    data = encoded.tobytes()
    app = b''.join(b'\xff\xe2' + struct.pack('>H', 65535) + b'\0' * 65533 for _ in range(3))
    data = data[:2] + app + data[2:]  # three 64 KB APP2 segments (an ICC profile, say)
    assert M.compressed_image_size(data) == ('jpeg', 64, 48)
    refused(compressed(data, 'jpeg'), 'is 64x48 px but the camera is 32x32',
            expected_size=(32, 32))
    assert M.image_from_message(compressed(data, 'jpeg')).shape == (48, 64)


@pytest.mark.parametrize('data, match', [
    (b'GIF89a' + b'\0' * 40, 'no readable'),
    (b'\x89PNG\r\n\x1a\n\0\0', 'no readable'),  # header cut
    (b'\xff\xd8\xff\xe0\0\x10JFIF', 'no readable'),  # JPEG without a frame header
    (bytes(range(256)) * 4, 'no readable'),
])
def test_data_without_a_readable_header_is_refused(decodes, data, match) -> None:
    refused(compressed(data), match)
    assert decodes == []


def test_errors_of_a_bag_message_name_the_topic_and_keep_the_type() -> None:
    data = M.serialize(compressed(png_claiming(40000, 40000)))
    raw = RawMessage('/camera/image_raw', M.COMPRESSED_IMAGE, 123, data)
    error = refused(raw, 'message on /camera/image_raw at log time 123 ns')
    assert '40000x40000' in str(error)


# ----------------------------------------------------------------------------- raw

def raw_image(width: int, height: int, step: int, size: int, encoding: str = 'mono8') -> object:
    return M.typestore().types[M.IMAGE](
        header=M._header(0, 'camera'), height=height, width=width, encoding=encoding,
        is_bigendian=0, step=step, data=np.zeros(size, np.uint8))


def test_a_raw_image_is_checked_against_the_camera_and_the_limit_before_its_data() -> None:
    refused(raw_image(100_000, 100_000, 100_000, 16), 'over the limit')
    refused(raw_image(64, 48, 64, 64 * 48), 'is 64x48 px but the camera is 640x480',
            expected_size=(640, 480))
    refused(raw_image(64, 48, 64, 100), 'needs step x height = 3072 bytes but holds 100')
    refused(raw_image(64, 48, 63, 63 * 48), 'step is shorter')
    refused(raw_image(64, 48, 64, 64 * 48, 'weird'), 'unsupported encoding')
    assert M.image_from_message(raw_image(64, 48, 70, 70 * 48),
                                expected_size=(64, 48)).shape == (48, 64)
