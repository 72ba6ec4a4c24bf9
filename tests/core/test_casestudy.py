

def test_builtin_table3_is_the_pinned_protocols_m_id():
    import numpy as np

    from igbt_core.models.builtin import TABLE3_M_ID
    from igbt_core.study.casestudy import case_study

    np.testing.assert_array_equal(np.array(TABLE3_M_ID), case_study().m_id_table3)
