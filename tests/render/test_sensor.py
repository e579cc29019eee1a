"""``kgdata.render.sensor``: the background camera's look (noise, blur, sharpening) measured on
the background and matched on the inserted objects."""

from __future__ import annotations

import cv2
import numpy as np

from kgdata.config import SensorConfig

# --- the background camera's look ---------------------------------------------------------------

def test_sensor_look_stays_on_the_objects_and_matches_the_measured_noise():
    from kgdata.render.sensor import apply_sensor, noise_level

    rng = np.random.default_rng(0)
    image = np.full((240, 320, 3), 120, np.uint8)
    region = np.zeros((240, 320), bool)
    region[60:180, 80:240] = True
    config = SensorConfig(blur_px=(0.0, 0.0), gain=(1.0, 1.0), jpeg_quality=(70, 90))
    out = apply_sensor(image, region, config, 2.5, rng)
    far = ~cv2.dilate(region.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    assert np.array_equal(out[far], image[far])  # the background keeps its pixels
    plain = apply_sensor(image, region, SensorConfig(blur_px=(0.0, 0.0), gain=(1.0, 1.0)),
                         2.5, np.random.default_rng(1))
    measured = noise_level(plain, region)
    print(f"\nnoise level read back: {measured:.2f} (asked 2.5)")
    assert abs(measured - 2.5) < 0.4
    assert out[region].std() > 1.0


def test_sensor_look_is_the_masked_steps_it_defines():
    """apply_sensor's loops give numpy's masked steps bit for bit, and draw what they draw: the
    gain on the region, the blur on it grown by 2 px, the noise (drawn on the region grown by
    the kernel's reach, in pixel order) on the region, rounded and clipped, then the JPEG round
    trip, kept on the grown region. The region reaches within 16 px of every border, so the
    box apply_sensor works on is the whole image."""
    from kgdata.render.sensor import (
        _NOISE_REACH,
        CHROMA_SHARE,
        NOISE_CORRELATION_PX,
        _unit_noise_level,
        apply_sensor,
    )

    image = np.random.default_rng(3).integers(0, 256, (64, 72, 3), dtype=np.uint8)
    region = np.zeros((64, 72), bool)
    region[12:52, 10:62] = cv2.circle(np.zeros((40, 52), np.uint8), (26, 20), 19, 1, -1) > 0
    config = SensorConfig(blur="draw", blur_px=(0.6, 1.4), jpeg_quality=(70, 90))
    rng = np.random.default_rng(1)
    got = apply_sensor(image, region, config, 3.0, rng)

    draws = np.random.default_rng(1)
    out = image.astype(np.float32)
    out[region] *= draws.uniform(*config.gain, 3).astype(np.float32)
    grown = cv2.dilate(region.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    out[grown] = cv2.GaussianBlur(out, (0, 0), float(draws.uniform(*config.blur_px)))[grown]
    size = 2 * _NOISE_REACH + 1
    reach = np.flatnonzero(cv2.dilate(region.astype(np.uint8), np.ones((size, size), np.uint8)))
    luma = draws.standard_normal((len(reach), 1), dtype=np.float32)
    chroma = draws.standard_normal((len(reach), 3), dtype=np.float32)
    field = np.zeros((region.size, 3), np.float32)
    field[reach] = (1.0 - CHROMA_SHARE) * luma + CHROMA_SHARE * chroma
    field = cv2.GaussianBlur(field.reshape(region.shape + (3,)), (size, size),
                             NOISE_CORRELATION_PX)
    out[region] += field[region] * np.float32(3.0 / _unit_noise_level())
    result = np.clip(np.round(out), 0, 255).astype(np.uint8)
    quality = int(draws.integers(config.jpeg_quality[0], config.jpeg_quality[1] + 1))
    _, data = cv2.imencode(".jpg", cv2.cvtColor(result, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, quality])
    decoded = cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    expected = image.copy()
    expected[grown] = decoded[grown]
    assert np.array_equal(got, expected)
    assert rng.bit_generator.state == draws.bit_generator.state


def test_noise_level_reads_the_sensor_not_the_table_texture():
    """Wood-like grain (stripes and knots, up to ±18 levels) plus sensor noise of sigma 1:
    the block estimate reads the noise (the old whole-table spread read 1.24), grain alone
    next to nothing."""
    from kgdata.render.sensor import _unit_noise_level, noise_level, sensor_noise

    rng = np.random.default_rng(3)
    rows, cols = np.mgrid[0:240, 0:320]
    grain = (12 * np.sin(cols / 4.0 + 2 * np.sin(rows / 23.0))
             + 6 * np.sin(rows / 2.5 + cols / 41.0))
    grain[rows % 40 < 20] = 0.0  # flat planks between grained ones
    table = np.ones((240, 320), bool)
    noise = sensor_noise(rng, table) / _unit_noise_level()
    image = np.clip(np.round(110 + grain[..., None] + noise), 0, 255).astype(np.uint8)
    bare = np.clip(np.round(110 + grain[..., None] + np.zeros(3)), 0, 255).astype(np.uint8)
    measured = noise_level(image, table)
    print(f"\nnoise on grain + sigma 1: {measured:.2f}; grain alone {noise_level(bare, table):.2f}")
    assert abs(measured - 1.0) < 0.12
    assert noise_level(bare, table) < 0.1


def test_gradient_at_chosen_pixels_is_numpys_gradient():
    from kgdata.render.sensor import gradient_magnitude

    image = np.random.default_rng(2).uniform(0, 255, (37, 53)).astype(np.float32)
    rows, cols = np.nonzero(np.random.default_rng(3).random(image.shape) < 0.3)
    rows, cols = np.append(rows, [0, 36, 5]), np.append(cols, [7, 52, 0])  # borders too
    expected = np.hypot(*np.gradient(image))[rows, cols]
    assert np.array_equal(gradient_magnitude(image, rows, cols), expected)


def test_a_sharpened_background_gives_sharpened_inserts():
    """A camera that unsharp-masks its frames reads sharper than a step edge; the inserted
    layer is sharpened until the same estimator reads the same on it."""
    from kgdata.render.sensor import apply_sensor, blur_level, unsharp

    rng = np.random.default_rng(6)
    table = np.ones((240, 320), bool)
    region = np.zeros((240, 320), bool)
    region[70:170, 100:220] = True
    insert = _rectangles(np.random.default_rng(5)).astype(np.uint8)
    plain = blur_level(insert, region)
    for amount in (0.4, 1.0):
        scene = unsharp(_rectangles(rng).astype(np.float32), amount)
        background = np.clip(np.round(scene), 0, 255).astype(np.uint8)
        reading = blur_level(background, table)
        frame = background.copy()
        frame[region] = insert[region]
        config = SensorConfig(gain=(1.0, 1.0), noise="none")
        out = apply_sensor(frame, region, config, 0.0, np.random.default_rng(0), reading)
        inserted = blur_level(out, region)
        print(f"\nbackground sharpened by {amount}: reads {reading:.2f}; insert {plain:.2f} -> "
              f"{inserted:.2f}")
        assert reading < plain - 0.05
        assert abs(inserted - reading) < 0.06


def _rectangles(rng: np.random.Generator, shape=(240, 320), count=30) -> np.ndarray:
    """(H, W, 3) uint8 grey random rectangles: sharp edges of many contrasts."""
    image = np.full(shape, 128.0, np.float32)
    for _ in range(count):
        y, x = rng.integers(0, shape[0] - 20), rng.integers(0, shape[1] - 20)
        h, w = rng.integers(15, 80, 2)
        image[y:y + h, x:x + w] = rng.uniform(30, 220)
    return np.dstack([image] * 3)


def test_blur_is_measured_on_the_background_and_matched_on_the_inserts():
    from kgdata.render.sensor import apply_sensor, blur_level

    rng = np.random.default_rng(4)
    table = np.ones((240, 320), bool)
    region = np.zeros((240, 320), bool)
    region[70:170, 100:220] = True
    insert = _rectangles(np.random.default_rng(5))  # the rendered layer: sharp edges
    readings, inserts = [], []
    for sigma in (0.0, 1.0, 2.0):
        scene = _rectangles(rng)
        if sigma:
            scene = cv2.GaussianBlur(scene, (0, 0), sigma)
        background = np.clip(np.round(scene + rng.normal(0, 1.5, scene.shape)), 0, 255
                             ).astype(np.uint8)
        readings.append(blur_level(background, table))
        frame = background.copy()
        frame[region] = insert.astype(np.uint8)[region]
        config = SensorConfig(gain=(1.0, 1.0), noise="none")
        out = apply_sensor(frame, region, config, 0.0, np.random.default_rng(0), readings[-1])
        inserts.append(blur_level(out, region))
    print(f"\nbackground blur read {readings}, inserts after matching {inserts}")
    assert readings[0] < readings[1] - 0.2 < readings[2] - 0.6  # the estimator sees the blur
    for background, inserted in zip(readings, inserts, strict=True):
        assert abs(inserted - background) < 0.25
    assert inserts[2] > inserts[0] + 0.8  # a blurred background gives blurred inserts
