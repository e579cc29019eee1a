"""``kgdata.io.png``: photo PNGs decode to the array given, with cv2, PIL and an unfiltering
written here, and every checksum of the file is right."""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from kgdata.errors import InputError
from kgdata.io import png
from kgdata.io.nocs import encode_png

SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "backgrounds" / "table_000"


def chunks(data: bytes) -> list[tuple[bytes, bytes, int]]:
    """(type, data, stored CRC) of each chunk after the signature."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    out, at = [], 8
    while at < len(data):
        (length,) = struct.unpack(">I", data[at:at + 4])
        kind, body = data[at + 4:at + 8], data[at + 8:at + 8 + length]
        out.append((kind, body, struct.unpack(">I", data[at + 8 + length:at + 12 + length])[0]))
        at += 12 + length
    return out


def unfiltered(data: bytes) -> np.ndarray:
    """The B, G, R array of an 8-bit RGB PNG, inflated by zlib and unfiltered here (Sub rows
    only: what the encoder writes); checks the zlib stream's Adler-32 and the chunks' CRCs."""
    parts = chunks(data)
    assert [kind for kind, _, _ in parts] == [b"IHDR", b"IDAT", b"IEND"]
    for kind, body, crc in parts:
        assert zlib.crc32(body, zlib.crc32(kind)) == crc, kind
    width, height, depth, colour, *_ = struct.unpack(">IIBBBBB", parts[0][1])
    assert (depth, colour) == (8, 2)
    inflater = zlib.decompressobj(wbits=15)  # checks the zlib header and the Adler-32
    raw = inflater.decompress(parts[1][1])
    assert inflater.eof and not inflater.unused_data
    rows = np.frombuffer(raw, np.uint8).reshape(height, 1 + 3 * width)
    assert (rows[:, 0] == 1).all()  # Sub
    rgb = np.cumsum(rows[:, 1:].reshape(height, width, 3), axis=1, dtype=np.uint8)
    return rgb[:, :, ::-1]


def images() -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    shapes = [(1, 1), (1, 7), (5, 1), (3, 5), (31, 17), (480, 640), (1000, 1100)]
    out = [rng.integers(0, 256, (*shape, 3), dtype=np.uint8) for shape in shapes]
    out += [np.full((1, 1, 3), 9, np.uint8), np.zeros((40, 30, 3), np.uint8),
            np.full((64, 64, 3), 255, np.uint8)]  # one byte value but for the filter types
    skewed = (rng.geometric(0.6, (200, 300, 3)) % 256).astype(np.uint8)  # long codes
    out += [skewed, np.cumsum(skewed, axis=1, dtype=np.uint8)]
    out.append(cv2.imread(str(SAMPLE / "color.png")))
    return out


@pytest.mark.parametrize("image", images(), ids=lambda a: "x".join(map(str, a.shape)))
def test_photo_pngs_decode_to_the_array(image):
    data = encode_png(image, photo=True)
    assert np.array_equal(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED),
                          image)
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(data)))[:, :, ::-1], image)
    assert np.array_equal(unfiltered(data), image)


def test_many_blocks_decode(monkeypatch):
    monkeypatch.setattr(png, "BLOCK_BYTES", 100)  # a block per row (3 x 40 + 1 bytes)
    image = np.random.default_rng(1).integers(0, 256, (37, 40, 3), dtype=np.uint8)
    assert np.array_equal(unfiltered(png.encode_photo(image)), image)


def test_a_view_decodes_as_its_copy():
    image = np.random.default_rng(2).integers(0, 256, (20, 30, 4), dtype=np.uint8)
    view = image[::2, ::3, 2::-1]
    assert np.array_equal(unfiltered(encode_png(view, photo=True)), view)


#: cv2's settings for the same kind of file (the Sub filter, Huffman-only deflate).
CV2_PHOTO = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY,
             cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY, cv2.IMWRITE_PNG_FILTER,
             cv2.IMWRITE_PNG_FILTER_SUB]


def test_cv2s_file_and_this_one_decode_the_same():
    image = cv2.imread(str(SAMPLE / "color.png"))
    old = cv2.imencode(".png", image, CV2_PHOTO)[1].tobytes()
    new = encode_png(image, photo=True)
    decode = cv2.imdecode(np.frombuffer(old, np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(decode, cv2.imdecode(np.frombuffer(new, np.uint8),
                                               cv2.IMREAD_UNCHANGED))
    assert abs(len(new) - len(old)) < 0.02 * len(old)


def test_codes_are_length_limited_and_complete():
    for counts in ([1] * 2, [2 ** k for k in range(40)], np.arange(1, 258) ** 3):
        lengths = png.huffman_lengths(np.asarray(counts), 15)
        assert lengths.max() <= 15
        assert sum(2.0 ** -lengths[lengths > 0]) == 1.0  # Kraft: complete
    lengths = png.huffman_lengths(np.eye(1, 19, 8, dtype=np.int64)[0], 7)
    assert np.count_nonzero(lengths) == 2  # a one-symbol code gets a second


def test_other_images_are_refused():
    with pytest.raises(InputError):
        encode_png(np.zeros((4, 4), np.uint8), photo=True)
    with pytest.raises(InputError):
        encode_png(np.zeros((4, 4, 3), np.uint16), photo=True)
    with pytest.raises(ValueError):
        png.encode_photo(np.zeros((0, 4, 3), np.uint8))
    for photo in (True, False):  # empty: an error naming the file, photo or label
        with pytest.raises(InputError, match="frame_color.png.*empty"):
            encode_png(np.zeros((0, 4, 3), np.uint8), "frame_color.png", photo=photo)


def test_random_small_images_decode():
    """Every shape up to 40 x 40 is as likely, bytes from flat to skewed (long codes)."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        shape = (*rng.integers(1, 41, 2), 3)
        image = (rng.geometric(rng.uniform(0.05, 0.95), shape) % 256).astype(np.uint8)
        assert np.array_equal(unfiltered(encode_png(image, photo=True)), image), shape
