import copy
import pickle

import numpy as np
import pymunk
import pytest

from envs.physics import BodyReader


def world():
    space = pymunk.Space()
    bodies = []
    for i in range(3):
        body = pymunk.Body(1.0, 1.0)
        body.position, body.velocity, body.angle, body.angular_velocity = (i, 2.0 * i), (1.0, -i), 0.1 * i, -0.5 * i
        space.add(body, pymunk.Circle(body, 0.5))
        bodies.append(body)
    return space, bodies[::-1]  # the reader's order, not the space's


def expected(bodies):
    return np.array([[*b.position, *b.velocity, b.angle, b.angular_velocity] for b in bodies])


def read(reader):
    return np.array(reader.read())


def test_reads_every_body_in_the_given_order():
    space, bodies = world()
    np.testing.assert_allclose(read(BodyReader(space, bodies)), expected(bodies))


@pytest.mark.parametrize("clone", [copy.deepcopy, lambda x: pickle.loads(pickle.dumps(x))], ids=["deepcopy", "pickle"])
def test_a_read_reader_copies_with_its_space_and_reads_its_own_bodies(clone):
    space, bodies = world()
    reader = BodyReader(space, bodies)
    before = read(reader)  # the C buffer and row offsets now exist
    space2, reader2 = clone((space, reader))
    assert reader2.space is space2 and all(b in space2.bodies for b in reader2.bodies)
    np.testing.assert_allclose(read(reader2), before)
    reader2.bodies[0].position = (100.0, 100.0)
    space2.step(0.01)
    np.testing.assert_allclose(read(reader2), expected(reader2.bodies))
    assert read(reader2)[0, 0] > 99.0
    np.testing.assert_allclose(read(reader), before)  # the original is untouched
