# Stage rules: filled in by the stage's issue.


def evaluate_targets():
    return []
