"""The dataset buffer, the novice's MSE training and the doubt classifier on toy problems."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tubedagger.loop import DoubtClassifier, Novice, buffer_add, buffer_init, sample_indices


def test_buffer_appends_masked_rows_in_order_and_drops_overflow():
    buffer = buffer_init(capacity=5, obs_size=1, action_size=1)
    obs = jnp.arange(4.0)[:, None]
    buffer = buffer_add(buffer, obs, -obs, jnp.array([True, False, True, True]), jnp.array([False, False, True, False]))
    assert int(buffer.size) == 3
    assert np.asarray(buffer.obs[:3, 0]).tolist() == [0.0, 2.0, 3.0]
    assert np.asarray(buffer.action[:3, 0]).tolist() == [-0.0, -2.0, -3.0]
    assert np.asarray(buffer.holdout[:3]).tolist() == [False, True, False]
    buffer = buffer_add(buffer, obs + 10, obs, jnp.ones(4, bool))
    assert int(buffer.size) == 5 and int(buffer.dropped) == 2
    assert np.asarray(buffer.obs[:, 0]).tolist() == [0.0, 2.0, 3.0, 10.0, 11.0]
    idx = sample_indices(buffer, jax.random.PRNGKey(0), 1000)
    assert int(idx.min()) == 0 and int(idx.max()) == 4


def test_novice_fits_a_linear_map_and_ignores_holdout_rows():
    key = jax.random.PRNGKey(0)
    obs = jax.random.uniform(key, (256, 3), minval=-1, maxval=1)
    target = obs @ jnp.array([[0.5], [-0.3], [0.2]])
    buffer = buffer_init(capacity=300, obs_size=3, action_size=1)
    # Held-out rows carry a wrong label; the novice must not fit them.
    holdout = jnp.arange(256) % 4 == 0
    buffer = buffer_add(buffer, obs, jnp.where(holdout[:, None], 5.0, target), jnp.ones(256, bool), holdout)
    novice = Novice(obs_size=3, action_size=1, members=2)
    state = novice.init(jax.random.PRNGKey(1))
    state, loss = jax.jit(lambda s: novice.train(s, jax.random.PRNGKey(2), buffer, steps=400, batch_size=64))(state)
    assert loss.shape == (2,)
    test = jnp.array([[0.2, 0.4, -0.6]])
    assert float(novice.action(state, test[0])[0]) == pytest.approx(float((test @ jnp.array([0.5, -0.3, 0.2]))[0]), abs=0.05)
    assert novice.member_actions(state, test[0]).shape == (2, 1)


def test_novice_without_training_rows_is_unchanged():
    novice = Novice(obs_size=2, action_size=1)
    state = novice.init(jax.random.PRNGKey(0))
    buffer = buffer_init(capacity=4, obs_size=2, action_size=1)
    trained, _ = novice.train(state, jax.random.PRNGKey(1), buffer, steps=5, batch_size=4)
    for a, b in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(trained)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_doubt_classifier_learns_a_separable_problem():
    key_x, key_test, key_init, key_train = jax.random.split(jax.random.PRNGKey(0), 4)
    x = jax.random.uniform(key_x, (400, 2), minval=-1, maxval=1)
    label = x[:, 0] + 2 * x[:, 1] > 0.2
    # Weight-0 rows carry flipped labels: they must never be drawn.
    weight = (jnp.arange(400) < 300).astype(jnp.float32)
    label = jnp.where(weight > 0, label, ~label)
    clf = DoubtClassifier(obs_size=2, hidden_sizes=(32,), learning_rate=3e-3)
    state = clf.init(key_init)
    state, loss = jax.jit(lambda s: clf.train(s, key_train, x, label, weight, steps=500, batch_size=64))(state)
    x_test = jax.random.uniform(key_test, (1000, 2), minval=-1, maxval=1)
    truth = x_test[:, 0] + 2 * x_test[:, 1] > 0.2
    accuracy = float(jnp.mean((clf.prob(state, x_test) > 0.5) == truth))
    assert accuracy > 0.95, accuracy
    assert float(loss) < 0.3
