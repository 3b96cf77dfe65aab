# Stage rules: filled in by the stage's issue.


def fit_targets():
    return []
