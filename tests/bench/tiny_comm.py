"""A tiny random-cross shared by the bench comm tests: short episodes, little to compile."""

from nsrl.envs.multiagent.random_cross import RandomCross


class TinyCross(RandomCross):
    """random-cross with a 12-step horizon, training on group 0 alone, two test settings."""

    horizon = 12
    test_settings = ("0", "0,2")
    test_episodes = 2

    def sample_setting(self, key):
        return super().setting_array("0")
