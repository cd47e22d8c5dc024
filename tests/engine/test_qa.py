"""The qa_flags column: the flag registry, the cell format and its documentation."""
import os

import pytest

from cropheight_jax.config import QAConfig
from cropheight_jax.engine import qa

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_join_orders_and_dedups():
    names = list(qa.FLAGS)
    assert qa.join_flags([]) == ""
    assert qa.join_flags([names[2], names[0], names[2]]) == f"{names[0]};{names[2]}"
    assert qa.split_flags(qa.join_flags(names[::-1])) == names
    assert qa.split_flags("") == [] and qa.split_flags(None) == []


def test_unknown_flag_is_an_error():
    with pytest.raises(KeyError, match="undefined qa flag"):
        qa.join_flags(["no_such_flag"])


def test_count_flags():
    names = list(qa.FLAGS)
    rows = [{"plot_id": "a", "qa_flags": names[0]}, {"plot_id": "a", "qa_flags": ""},
            {"plot_id": "b", "qa_flags": f"{names[0]};{names[1]}"}, {"plot_id": "c"}]
    c = qa.count_flags(rows)
    assert c == {"rows": 4, "rows_flagged": 2, "plots_flagged": ["a", "b"],
                 "by_flag": {names[0]: 2, names[1]: 1}}


@pytest.mark.parametrize("n_result,n_frames,flag", [(4, 4, True), (5, 5, False), (5, 11, True),
                                                    (6, 11, False), (0, 0, True)])
def test_few_frames(n_result, n_frames, flag):
    assert qa.few_frames(n_result, n_frames, QAConfig(min_frames=5, min_valid_frac=0.5)) is flag


def test_every_flag_names_its_threshold_field():
    fields = set(QAConfig.__dataclass_fields__)
    for f in qa.FLAGS.values():
        assert f.modality in ("any", "depth", "side_rgb")
        named = {w.strip("`.,()") for w in f.threshold.split() if w.startswith("qa.")}
        assert named, f.name
        assert {n[3:] for n in named} <= fields, f.name


@pytest.mark.parametrize("page", ["data_schema/README.md", "README.md"])
def test_readmes_list_the_flags(page):
    with open(os.path.join(ROOT, page), encoding="utf-8") as fh:
        text = fh.read()
    block = text.split("<!-- qa-flags:begin -->")[1].split("<!-- qa-flags:end -->")[0]
    assert block.strip() == qa.markdown_table().strip()
