"""Reduced networks of the bundled grid cases (generated; do not edit).

Written by ``python -m kuramoto_env.make_grid_data`` with pandapower 3.5.6,
at the default ``xd_prime = 0.3`` (``kuramoto_env.power_grid``) and,
as ``<case>:published``, with the published machine reactances; the tests compare them
with a fresh reduction.
"""

import base64

import numpy as np

__all__ = ["reduced"]


def _f(text: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(text), dtype="<f8").astype(np.float64)


def _i(text: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(text), dtype="<i8").astype(np.int64)


_DATA = {
    "case9": {
        "gen_bus": _i("AAAAAAAAAAABAAAAAAAAAAIAAAAAAAAA"),
        "bus_number": _i("AQAAAAAAAAACAAAAAAAAAAMAAAAAAAAA"),
        "rating_mva": _f("AAAAAABAb0AAAAAAAMByQAAAAAAA4HBA"),
        "emf": _f("wMBxOh6F8D8xyaNJhnDwP2OKJqCxAfA/"),
        "theta_star": _f("a1fa2glvtT9S3VWpCf/UPwhJ4z+2wsY/"),
        "machine_power": _f("3PyadocG5z8UrkfhehT6PzMzMzMzM+s/"),
        "coupling_upper": _f("KCemdnnH9D/SpE0T0JXzP20o45TRRvg/"),
        "conductance_ratio": 0.22738839986714549,
        "base_mva": 100.0,
        "f_hz": 60.0,
    },
    "case39": {
        "gen_bus": _i(
            "HQAAAAAAAAAeAAAAAAAAAB8AAAAAAAAAIAAAAAAAAAAhAAAAAAAAACIAAAAAAAAAIwAAAAAAAAAkAAAA"
            "AAAAACUAAAAAAAAAJgAAAAAAAAA="
        ),
        "bus_number": _i(
            "HgAAAAAAAAAfAAAAAAAAACAAAAAAAAAAIQAAAAAAAAAiAAAAAAAAACMAAAAAAAAAJAAAAAAAAAAlAAAA"
            "AAAAACYAAAAAAAAAJwAAAAAAAAA="
        ),
        "rating_mva": _f(
            "AAAAAABAkEAAAAAAADCEQAAAAAAAqIZAAAAAAABghEAAAAAAAMB/QAAAAAAAeIVAAAAAAAAggkAAAAAA"
            "AKCBQAAAAAAACItAAAAAAAAwkUA="
        ),
        "emf": _f(
            "wyzUPUGL8T/KPdCtFiHyP7P6y/rlr/E/eTyvvWhk8T+mq3VeAGDyP8UBr31cs/I/BcWScphS8j+Xs9hi"
            "0QbxP/f4T8WjI/E/QPsr24ZW8T8="
        ),
        "theta_star": _f(
            "vboxJW7isL8cJmF5jFvSPz7MWw+5js8/jl++dZ0q0T/0dO2Et8PNP3vkLshE7tA/jkLoVslb1D+MTU3p"
            "ynzOP6moAEDoTNU/DQZbueUCfL8="
        ),
        "machine_power": _f(
            "AAAAAAAABEDJsb57Zh0bQAAAAAAAABpASOF6FK5HGUBSuB6F61EUQAAAAAAAABpAZmZmZmZmFkCamZmZ"
            "mZkVQJqZmZmZmSBAAAAAAAAAJEA="
        ),
        "coupling_upper": _f(
            "LsoceyEN9j+/WI8VBkb4P/qSfBnmgfE/MsKaiPc65z9IKwYOKnr0P4loYsty6+0/s2IQblCZC0B+8usS"
            "07UAQIzJCLLLKQtArj5wcaB4B0B/sBWhqMTnP7IfCMuoY98/JAVieerK6z9SzKBLSE3kP7pa0LtWa+c/"
            "kagGy6+q5D/8tHRoNVoCQDQFVQhS8+0/YB8ctnTe4z/GsdNC8oPxP0iSOjGWl+k/NvEt8E8A6j9K+dOt"
            "AhnoPzRoHRhxBAFAtohWYbqgDECox+lagkP9P7KhBb1HYvU/FMl0B9iS5D8FfDPUC3/qP8R67W9ZKuk/"
            "3G/8OUSX8z8wnWuWdqDsP+++QMZDUNs/OL7R91+A4T9E6OtP12PgPxjdWSGMpxBAoM5sUHIQ6D+4Facw"
            "sfvuP/HT3cxlZ+0/jLxaTqWU4T+24VRs9qHmP4XVp8q+eOU/s4yToo3V+T/Z66XtXEX7P1qsQ2vsv/E/"
        ),
        "conductance_ratio": 0.8286478202867675,
        "base_mva": 100.0,
        "f_hz": 60.0,
    },
    "case118": {
        "gen_bus": _i(
            "AAAAAAAAAAADAAAAAAAAAAUAAAAAAAAABwAAAAAAAAAJAAAAAAAAAAsAAAAAAAAADgAAAAAAAAARAAAA"
            "AAAAABIAAAAAAAAAFwAAAAAAAAAYAAAAAAAAABkAAAAAAAAAGgAAAAAAAAAeAAAAAAAAAB8AAAAAAAAA"
            "IQAAAAAAAAAjAAAAAAAAACcAAAAAAAAAKQAAAAAAAAAtAAAAAAAAADAAAAAAAAAANQAAAAAAAAA2AAAA"
            "AAAAADcAAAAAAAAAOgAAAAAAAAA8AAAAAAAAAD0AAAAAAAAAQAAAAAAAAABBAAAAAAAAAEQAAAAAAAAA"
            "RQAAAAAAAABHAAAAAAAAAEgAAAAAAAAASQAAAAAAAABLAAAAAAAAAEwAAAAAAAAATwAAAAAAAABUAAAA"
            "AAAAAFYAAAAAAAAAWAAAAAAAAABZAAAAAAAAAFoAAAAAAAAAWwAAAAAAAABiAAAAAAAAAGMAAAAAAAAA"
            "ZgAAAAAAAABnAAAAAAAAAGgAAAAAAAAAagAAAAAAAABtAAAAAAAAAG4AAAAAAAAAbwAAAAAAAABwAAAA"
            "AAAAAHMAAAAAAAAA"
        ),
        "bus_number": _i(
            "AQAAAAAAAAAEAAAAAAAAAAYAAAAAAAAACAAAAAAAAAAKAAAAAAAAAAwAAAAAAAAADwAAAAAAAAASAAAA"
            "AAAAABMAAAAAAAAAGAAAAAAAAAAZAAAAAAAAABoAAAAAAAAAGwAAAAAAAAAfAAAAAAAAACAAAAAAAAAA"
            "IgAAAAAAAAAkAAAAAAAAACgAAAAAAAAAKgAAAAAAAAAuAAAAAAAAADEAAAAAAAAANgAAAAAAAAA3AAAA"
            "AAAAADgAAAAAAAAAOwAAAAAAAAA9AAAAAAAAAD4AAAAAAAAAQQAAAAAAAABCAAAAAAAAAEUAAAAAAAAA"
            "RgAAAAAAAABIAAAAAAAAAEkAAAAAAAAASgAAAAAAAABMAAAAAAAAAE0AAAAAAAAAUAAAAAAAAABVAAAA"
            "AAAAAFcAAAAAAAAAWQAAAAAAAABaAAAAAAAAAFsAAAAAAAAAXAAAAAAAAABjAAAAAAAAAGQAAAAAAAAA"
            "ZwAAAAAAAABoAAAAAAAAAGkAAAAAAAAAawAAAAAAAABuAAAAAAAAAG8AAAAAAAAAcAAAAAAAAABxAAAA"
            "AAAAAHQAAAAAAAAA"
        ),
        "rating_mva": _f(
            "AAAAAAAAWUAAAAAAAABZQAAAAAAAAFlAAAAAAAAAWUAAAAAAADCBQAAAAAAAIGdAAAAAAAAAWUAAAAAA"
            "AABZQAAAAAAAAFlAAAAAAAAAWUAAAAAAAAB0QAAAAAAA4HlAAAAAAAAAWUAAAAAAAMBaQAAAAAAAAFlA"
            "AAAAAAAAWUAAAAAAAABZQAAAAAAAAFlAAAAAAAAAWUAAAAAAAMBdQAAAAAAAAHNAAAAAAACAYkAAAAAA"
            "AABZQAAAAAAAAFlAAAAAAADgb0AAAAAAAEBwQAAAAAAAAFlAAAAAAACwfkAAAAAAAMB+QJqZmZmZKYlA"
            "AAAAAAAAWUAAAAAAAABZQAAAAAAAAFlAAAAAAAAAWUAAAAAAAABZQAAAAAAAAFlAAAAAAAAIgkAAAAAA"
            "AABZQAAAAAAAAFpAAAAAAAAYhkAAAAAAAABZQAAAAAAAAFlAAAAAAAAAWUAAAAAAAABZQAAAAAAAAHZA"
            "AAAAAACAYUAAAAAAAABZQAAAAAAAAFlAAAAAAAAAWUAAAAAAAABZQAAAAAAAAGFAAAAAAAAAWUAAAAAA"
            "AABZQAAAAAAAAFlA"
        ),
        "emf": _f(
            "yRWYvHo/7j9lDuzLAX7uP63YWBTDnPA/es+K89E58z/IMNeyJszwP9NB8CdAXvI/EGxfdba/7z+TqvCC"
            "bPjwP4kDSIgWXO0/veK/TL9M7j/RlqtMc8vxP2O9ppKPvvA/ZfctdP5e7z8zRTwPoPzwP4YdGXd9Me0/"
            "2Je2V5t07T++3xTt7g7wPz3C+auQ7fA/9Pr7SGrC8T9L7pLfLsvvP7o7JSxydPI/4LdoNkf/7j+C4y/1"
            "MO/uP3ULnrtLTO4/qMXNOiZ78T8QYO00n+ruP9fvASJRB/A/9v++xT5B8j+LFLU3NCzxP9pUPniCdPA/"
            "BMLRqZQ38D/AlRF2FUXuPy+MGqXRUvA/NalffpcX7j+TbpgqgrbuP9RJuCRurfA/lNdtkXw28j/fAdzQ"
            "kD3vPyep9vF3BvE/GpFn01OO8D8eYkhFcKbyP3RRpeLxE+4/tOq7qY1T7j/Na49qPKfuP5mG8WIb4PE/"
            "8w/fFf3E8j/GjsPt4E7vP30LdhxZDu0/cZ3wLRMg7z+vbvjG6CnvP7sSt7WsVe8/a2Sqasak8T+bNA4x"
            "7TbwP6pyYF5WQfo/"
        ),
        "theta_star": _f(
            "Ws2fM4lxyD9VLzV3iFzRP29K//Xcn80/qk7Zy6531z+I0s0LbjTrP1+N/bBHstU/2jdzJWSQyT8uoA2/"
            "6D/KP9xY1glJNck/6Y52KR2Q1z+1o8QhumflPx4mtIYaoOc/VzJYs2Fm0T/elFtZNW7PPzuU56PpytA/"
            "Q3eHWiCkyT9eJAEGXp/IP958HiZnq8A/nT04ymhBwz/DB5auMsnXP4i2oY6ZMuE/jb9Dz7PY1z9MI1eJ"
            "UMfQPxLQzpS7/NA/91l4f8dJ4D9QXxte/qHjPxBUFzebNdo/PnrkVVQs5j+jPtZiZzXmP08ic5m4i+Y/"
            "b6Tcu09D2T/VDkkIBJHXP11PbLHbkNg/15RVT0A12D/lcgSSl1zYPyUikSby5t0/FIkzQqT15j86SWlZ"
            "+zHiPxGvkVFq7uE/em7jyM447j+EIfS7AaLiPzhVm7vFo+I/5Ub9kJfv4j+RCXWlAUPeP/jjSGcoxeU/"
            "GC8SGRjT3z+ioYz74VHYP8oXroohFtc/w9PzVNqq0z+QI3hLYEvUPxjLjwgsb9s/zYXz4iPV0D8kgNvG"
            "JTHPPyheaHjASN4/"
        ),
        "machine_power": _f(
            "AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAASQDMzMzMzM+s/AAAAAAAAAAAAAAAA"
            "AAAAAAAAAAAAAAAAAAAAAAAAAACamZmZmZkBQB+F61G4HglAAAAAAAAAAADsUbgeheuxPwAAAAAAAAAA"
            "AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAABSuB6F61HIP1K4HoXrUQBAuB6F61G43j8AAAAA"
            "AAAAAAAAAAAAAAAAzczMzMzM+D+amZmZmZn5PwAAAAAAAAAASOF6FK5HD0Bcj8L1KFwPQN1WfwAZkRRA"
            "AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAFK5H4XoUE0AAAAAA"
            "AAAAAHsUrkfheqQ/SOF6FK5HGEAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAClcj8L1KARA"
            "mpmZmZmZ2T8AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAArXo3A9Ctc/AAAAAAAAAAAAAAAA"
            "AAAAAAAAAAAAAAAA"
        ),
        "coupling_upper": _f(
            "TgQQ1e1jyT/0FYuu2cTLP/negVu6bMU/TA8oLOU12T+cuyCCfd7gPwh4D3Bc2rQ/OKrB7b5zsT9Sdm4K"
            "o0muPz4Ez3PWH5A/Upk2VM0GtD9fqNFd3km/P06Io1YY95k/2FVNL/3xpD/ISdgzGZabP6Q45RiER6E/"
            "8lHA/OrXoT/kjRuhROiXP0hwyog0AI0/LK5FEYQDeD+AteD0rOGOP1win7198Ww/8KH4Xf7JYj/cDh8e"
            "0gZjP+5/kBqsHYA/rSXHfnNdgT+wQGwU5MpqP371hC7YkKI/pO1eclOPlj8+CXZMo3iVPwQwDI6tU24/"
            "KOfQLvK1fT8yZq8jXPJsPwNqc/AJZWI/guIHyYLtWT9YTO4kArNbP+2MFS/gCIY/9APv4pE8PD+ta5hL"
            "EE0tP+uDBy10LVk/Mfv+OjYnKz+jtYtkmH0oP8bPtuaCcTM/UCCwP00wRD+W7iyd+lpbPxLkLyW8lD0/"
            "VlRCjnq4LD/yP6q+p2koP0Rzs9Yc/iQ/9a/kY/krID/wUHz+jHYgP4hQ58qBnB0/5+TQO8TXsD/mFHal"
            "ha18P6islNtlyNA/tHlbyApX0D/4KKHSHzrjPwHzXKf8pd4/pEC8XoFctz8e6v85S0y0PxYqLDVmT7E/"
            "juqKf2bikz+TUtgebQi6P2SeOnDR/cQ/EK0H//Scnz+UQKP9tgCpPwYuu1pSoKA/7u8/DejDpT9KP6QB"
            "94OmP9WTSVXBSp4/Dqt2byhnkj8ucv5QGaB+P3AqdqLg25M/XAPWMbHEcj/JUGJm0WRoP+43Vjvkr2g/"
            "1yISkhcihT8/SsgVYtaGPx7+cLY/mXE/uxRx7wh/qD95aI/5jIedP6aH6Ljn5Js/aj9dR/EEcz/KmZxk"
            "+V+CPx4moRukFXI/7vMv3vBQZz/DN8Q3WaBgP0KTZbbvAmI/4LIcaO3VjD+mvS7e1WlCPwJejmKaHTM/"
            "apwrGudwYD+4od97c7sxP9iaAPhz/y8/3oHURuxmOT/wyFOp52lKPyUBhMOw4mE/HdHoJnFYQz9biQpu"
            "UsgyPza5yEJJ7i8/z4JhMpF1Kz8X3aSTVCglPyY1Dl/JiyU/+FmVOIRfIz8QVmsd+uezP0au4oMl3oI/"
            "6W45MapszD9IIKqA1bjgP1BHpS8FuOM/ToPcy9FuuT8UQMdp63+1P1A/WYlNkbI/cuJmUvoplD8CMk/k"
            "xWS5P3GvEsiWAcQ/BMSytz4voD++z/uKbPupP+pJfIvJJqE/aJnkjGu4pT90xPMtq3CmP+TJPZ1fGZ4/"
            "Pu/ZKJdDkj9UpQ4b0Uh+P9wMck5+hJM/VPbOzGRVcj+eDLuEX89nP4CKsIJqG2g/eqBfhEh6hD9Yk/Fk"
            "HRWGP3JzMdjMB3E/frCfCWehpz8xmVsH8KacP0TGdCBRN5s/dNrO/yoLcz9zkImeq5eCPwrednAYKXI/"
            "9B2IP0cqZz924QpsUWBgPziZS65Kj2E/SlBZ+ef7iz8EpMk8J+pBP4xqMDa9lzI/zkGEYLn1Xz8ENbAf"
            "5DsxPz8NBEhUFy8/GoFN+sWuOD+UfPe5aqNJP+FNbJkQXmE/prs8UDXIQj9P8nx1VTwyP+HwdRxBAC8/"
            "8CTk05SoKj9cr9nCtYkkP5p3NqwO6SQ/63hTbdDNIj9sv9dnWte0PwzmSCe3PII/ucvfQ5Id8j+Abd9Y"
            "YpXZP+b9SVU0ars/6umlRsWYuj+yWZs1pYS1PwrDFaGb0Jw/ntXzJQB0xD+OTR2IZSvRPxz1kdwJpqY/"
            "GteQuJNgsT9sf7OuaHGnP0ECrb8hQbA/WEi6VkPcsD/qFfs0ldWmP/QHqdUWzps/BJfPCaxWhz842lwK"
            "2KGeP6ZZRElQVn0/rbSDFR0Ycz+IDhB4wU5zP1LEkCQ9zZA/N7lwvLoykj9SU1RJ7wF8P8CpBLUNkLM/"
            "HVvOsv5apz/eZQm64tSlPx4hawUsU3w/FrEChWi2ij/JEbXuxLh6Pz7qXMo7onE/UM8/bYqWaT9ckD7b"
            "pEpsPxDiaiDB2JY/Zv3r5ynwTD8Ww9g/CfM9Px9S9LEs1mk/pj4MTwfmOz9RcnTauSk5P9Oc+QBZBkQ/"
            "BLW4kTXjVD8+c867GT9sP0emh0SGfU4/6mPv3FqbPT+Kuj9vEyo5P+QoESwFoTU/RJo683OjMD8k7oo/"
            "jeUwP53fWIoaby4/rB2PJ6FAuz8sDIetXwmOP+sZRvHfGu4/oh+ut7Ei0D8s/2evpEvPPxgSllJfUck/"
            "XBmmczvgsD/s2VFu9vrXP4hYq9pwHeQ/JUGqF1KZuj9KBSGy92rEPxD6jzlAiLs/mD5lYO8kwz8BFVS/"
            "k9rDP95f8vNZ47o/lSxMZMxcsD8bN9tkrICbP+X/blAFBrI/pkx2ajxFkT8sbXkKiXqGP/aEhepuu4Y/"
            "JCycJWHLoz9aKch8iGelP9aqRwIoeZA/r+LzWUH2xj8o2OdhDnS7PzzIjWPKork/KBgC1MehkD+cIEt4"
            "JTufP+iPceXkSo8/W1kiofi1hD+DtegX7hF+PyuKtN7vo4A/bJyxEfrhqj81thrvqvdgP6ZJ6GxOgFE/"
            "AvGeT8c+fj8FvAhWjlhQP/7HJp/5dk0/UTHIxoqAVz8UWFc0ropoP26ILZ1FlYA/GGAe2rHcYT+XnYQX"
            "zlhRP0DGFHJTfE0/QsQWADxUST80uMkOmHNDP23LuMXLsUM/xL3FdF/EQT/qRb+MUAbQP2ScxOH8oaE/"
            "2OAV18grzz+mWTIZ74HJP+Gm00UyYMY/lypRvgDApj8sk+kJEEHLP/xsLa/izNQ/vsFCG5Zzsj/GumkZ"
            "gCG+P71BfVkNurM/Uha5/VcIuD+YYBHv9cm4P0CV7YhQj7A/YK3QQDkRpD/GDuSPqY2QPx77qM4pK6U/"
            "U0Q/GVG4gz/bcjIcdJV5P0zhPrcV63k/gvpqiAXIlT8HdQrHF22XP3CCEMYhFoI/4kuANIf+uD9D1fni"
            "fIuuPyIFhoiLO60/2AVM5OAkhT/5oObYju2UP1myqDMwP4Q/7bZa50F4eT9qFt/4Gc5xP3Pno89/1XI/"
            "uND7YWrUnT88WAw6ESxTP1zYXEHb5kM/as1xf4EVcT9InOmojmtCP156oZ62nEA/xPPuYt1dSj8I6pmZ"
            "0VdbPya9axvGiHI/MO4C1vwLVD9LOlgIpnZDPwxsNf5Ri0A/zqKMr2J0PD9oDzlmluw1P/4Y75mAUzY/"
            "4gXLWyoTND/D3bSgsl7IP0LtdPdlV5M/m7/1xhDKzD84eJ3fFU3OPzS2617vwKU//g+pQ5I+xT+2LQfJ"
            "vWDMP14VTwMYnrA/jFa/60DNuz/+vYaBjSmyP7QYemzWm7g/irwpZG44uT+04kAE9ZOwP+zIpvlO8KM/"
            "306fn7/5jz+InIi1c6ajP2wh9elGh4E/SFDTsXicdj92fMOPLvt2P1rUFMFnMZI/lpf0Nhw/kz9kO23B"
            "6ul9P9Bc1wbOJbQ/0LCQbbHQqT8Q3gU5AfOoP4XSI20KgoM/9C2frxnqkz9Gb3mf2duCP9Sw0nI6+HY/"
            "HVcvneQ4bz9bBAjsZdVvPxjJO/98t5g/0sDs6vYTUD++YsCLJLBAPykCfIk5jGw/vWPjqF3DPj9qP7j5"
            "hbg7Pww6PGsp/EU/hxK9qG6vVj/6DJDKftBuP7S+dKH5qVA/uanjq9gtQD8qmWJ0PoE7P4exR8Qbpzc/"
            "Ovycm0w5Mj84cIHNmo4yPyRbfl2wrzA/4H8u6D6jxj/Ycw4h+3+PP0pAmnjjxdE/DCACdGc8qT/+yOIT"
            "zD7IP3QPt9Tn188/PykdsyBtsz9JrcLy11jAPx1BkGnkSbU/vpMMpeo3tz9MO3YgXKS3P3Z/6dklrK4/"
            "ZJUJLbyBoj+I7IRmL4SOPzVvypNF2aI/gsU4NaoHgT8WONDqLgF2P8j5/WsLWHY/DttelBUEkj+kwuZ+"
            "kSaTP5eJIgxPtH0/DY4A5fQotD9pbO6Rl3SpP9QZMGJ+k6k/HmUKMJ7fhT9jEzqIIvqWP1WB3l3rUoU/"
            "Ns0LII8seT8Oxl7ODKpwP3U6ZbZgbXA/o/c4J+MsmT9iFtoOBX5QP4XIc9kzGUE/n8z5JoYxbT8HDaNI"
            "B3U/P831tCPRUjw//UkfL1l4Rj+1YffIdh1XP607g0/8bm8/HjhJ6Hf8UD8gotFDI35AP+e24lmLCTw/"
            "xCHU+SIbOD8jsEcM6Y8yP2yzMULh4TI/3sd11xn9MD8wy7XcT7TKP/oJ+8PKq48/JiM21PZ8qD+LSHLm"
            "SbPEP0DQ5c4fqck/g1u5PUR1rj82FK39L0e4P3r17eherLA/S9nYVZ2YuD/uuySRSNi4P+ElOg3fna8/"
            "lMzL5goDoz8VNin4QjCPP6KMQAMdxqI/JmzBQziOgD/+FTrfVFJ1P4yTZuDYsHU/wFsu7ibikD+29hen"
            "/cKRP5qzHpR2qXs/lugc4F54sj+co7YPJAWoPy7BBWu2Hag/MqhoLpYDhT8u6ojWCU6WP98QNF36koQ/"
            "+r9qdj4OeD/N3mDA0ZdvP7yvUcpNxW4/hPFdKJZilz+iLQXass1OPzCi9I3J8D8/IeRzPJc4az9QK06a"
            "xVI9P/RpAu6+ZDo/rXcljXfuRD/STo3M6ntVP6Dtfw3TPW0/zISYWJ+aTz/WY+CokK8+P05NPekmFTo/"
            "vO5rX/BsNj//OgccuUQxPzXTqHQckTE/BOEblxOcLz+D6Lr4ZAfDP7krmER/K40/U0C0MSxu3j/UAsQ1"
            "p23VPwBogP6mt70/cof11F2Zuj8g52b/OZLAP8W/rULgipU/wMJ/BfYYlj/OPivgekiOPyosqYIhdYQ/"
            "/AZg5x/3fT+m2UZ1FOaUP4JYaQNEP3M/Q2OmxMXraD8e1egMWkdpP77dgd1u74Q/apQZGMxahj/kTdZa"
            "GkpxPx6RBfQFqqc/pB36n/pLnT8mohleupXEP/9zOmBVnro/dtJqgd4K0T8GCDKzPMS7P7qaFmktf6k/"
            "yweqUmdwmT/+NMyFCBSMP6Zmg3u9Daw/G7HNDrpcaD+SSqrMliBZP1pAUdwO34M/wyGPZocqVT9OCT+R"
            "rq5SPwtuOEHwSl0/Xmf1Bbeaaj/A9sXeYAaDP09xLbFNd2Q/FhNhSJrgUz/QxJAyguRQPxFdcCpIA00/"
            "8a4bLvhBRj+qnyZAy35GP9gdcveOUEQ/F+sPaVpqrT8cvQ7NS06RP71xt9yyughAXrvhoffP4D+st7Xi"
            "yUrYPwGxWY3qPNo/qvlY0njXuD9Odti/3qm5P1plpE9sVbE/DdEzKN1zpT/HPn8YeVaUP/iP3OgRA6s/"
            "lK9woNKMiT9d3C9xGpmAP/zKy6OOzYA/Jg+2RZPNnD+EKInsPv+ePw6Kv67v5Ic/ehWZ6HWKwD/UeSVg"
            "1AG0P2/wJJbwzMU/2KuCW1nttT/g301vsO3KPxGXU5q8bbY/3L1znyWcpT/0IW72UMmWP7x2hIOYeI0/"
            "9G3eiKxisT+zjtJFoa5qP4dXM+EcVVs/gnlo4Rpbhj9dV0g6jvtXP1SfXyV1S1U/7YcJdD/fYD/gZC6T"
            "YzFwP1CWknyZn4Y/HD4cLyZBaD90/dxl3Y9XP910CSp7BVQ/gCTy0I4tUT8mPu4E4UhKP+n7J2H8b0o/"
            "Lo+4DeTwRz/IxmTo11rNP6ObpfdgcJ8/zINRlY7I2D8lgYfYDufUPyueQ+b+RdQ/ouLYwnJSwz+uWIRJ"
            "wwjEP+ncUo5lMbs/COvnhB6tsD8CaUgpkZadP5KiWDnjmrM/U/lbln7Kkj84Hr9amnSIP36HF/K7u4g/"
            "7h7MvZ2LpT/O8DfWSkanP5dwcOXp6ZE/+tuLtFPwyD+9WyiIV9a9P4R/MA8XosU/5C3RrSsksD8/o/Ll"
            "YxXDP7B/U17dTrA/4NhMoGSaoD/Kxz1SJNWSPxarzIO40ow/vgpciCtZsz8gUFFpflFrPzKezN/1DFw/"
            "Eh6S0YF3hz80Dju/z0FZP0eI+QCRkFY/Et5v2l7vYT82dT7TKttxP4pfI04+lYg/qn0Pvyxmaj9yNZYy"
            "hKRZP05Ipo5wylU/2GOEm0S0Uj+O59V1iqhMP4u/noKl5Ew/NuomJBYhSj9IEhJH/BnSPw6F7pB/AKU/"
            "99fMH6qE0z9A9zmg4BfUP+q6YHxo+J0/pG7ILJTYnj+I67tX5J6UPyVSWAQRXIk/CpAlUFtPdz9G897t"
            "O2mOP8LA5+irWGw/50Z9oi5iYj8Y8kC5rKBiP+uJ6WJwVn8/pHBINT7QgD92+RuAMvdpP8K97XcM5KE/"
            "INJ6WXDllT94riImDj+mP6hOucNVa5U/EIkMWVxlqj9gpQWupv2VP4StRwciOYU/tGsgObiSdj+lhK+y"
            "QtltPzOxNPm97pE/goo1NBZUSz/qmgotCiM8P5TIgCpACGc/hgD+626vOD+u170pAvY1PzN/wBVWWkE/"
            "HA7W8wW3UD9eTofCgFNnP5ZFXgxOFkk/s6Cz/KtdOD/akOkc/bQ0P9Y5OCvnxzE/RPt29s5GKz86DTSV"
            "+o4rP4hseCVT5Cg/H7318/favT+OfaIi+KmAPwOPxUMfe9M/GuHU0FlBpz9iT9siB+ynPyALthyl3p8/"
            "Wuk1ZV5ykz815fO/4AOBPzYJ0wkM6pU/xjiIiTBedD9FaaT5EmlqP0BI07/uw2o/uOwYdddthj9AF3Iy"
            "mw6IP5HskF0ZlXI/xjnUYzWWqT+4Lys/kGOfP8Grvw8Gh6g/FrOijMS1kz8OSO+2rbKnP6KfKES3D5Q/"
            "GvykXBsIhD9AshYO6kB2P1GTc5WbSHA/xtNRCLkplT/G9Qc+raVOP+GR/YldmT8/ED0JV0g6aj/sI4bx"
            "dSo8PzDBFwP3Jjk/FVQXQEnpQz8eKkkqt51TPxEzuwLoIGs/DlXn0+w1TT8CNMQCZ148P/xtGugbHDg/"
            "knkeQoq1ND+VpiJQZswvP7JNVAYGFzA/gLTjYOgJLT+NAL1NKPDFP0qq7CchF4Y/D7EbVwylnz/LisCa"
            "ekWgPzAbi8BYuJU/9sHBeOG4ij9+zSobt694P0yUSsPEE5A/RnOLEAnhbT+SlsJ2r15jPxJaa7KooWM/"
            "zKtuBWxygD+xI008haGBP8oU/mU8PWs/djDbvnq9oj8YoqthuwCXP6UbUAR0Qqg/VD16Wr7Mlz9OQXjQ"
            "vXKtP6MAgAxle5g/ZDOEkimGhz8s0hs0BOh4P7dW84Q6R3A/irq0VuZckz8SIMcEKLtNP0y+Y8QPoT4/"
            "grwqYmgEaT9AzhpUuMw6Pw8ETQOX1Tc/uAZuNafRQj9Cj0hVWxFSPyHl9Wm6P2k/HvmYDM8pSz810Z+e"
            "w2E6PxeprqSlazY/orAKYfdAMz+9Ur+FFostP5EbphyJ3C0/qMnDMiL3Kj9cZ+ulSJLBP06w/6oKroE/"
            "uHcwaFhN1j/rnWlZryPKP6vOhIBKOr8/XNUaDnrsqT+KbaEN/c+8P1xydPghz5c/nbG7C+9ijj9+76eA"
            "TBKPPxFamlOLvKU/5sARucIepj8SP7Pd7XWRP6He/KDBEcY/RCvd2SOsvz9Q8xNUjdu4PwLCyAcbHoI/"
            "4NKjUcFShj8S/jJgVtt+P4yNF6b1s3s/KnFkYPWkdz/gJMgVISN+Py4zmHSeC6k/xfBdSSNSXz/bVtF5"
            "mElQPzN1Ruz8MHw/aQhvnj1sTj887SVOloBLP4IjgcN91VU/+Mg9a77nZj+OQKsesep+P/uKkR+RvWA/"
            "0UhphYhAUD8MtdgzWKFLP6IJRpW1xEc/V9t3Fs5UQj+ESX2m6bJCP/bdh7sQzEA/+UmeHPAxsj9kdPD3"
            "J/CgP/2yj1SWY8s/o29Bf3dTwD/GQKtnR/epP9K/g/uder0/E4L0Tix4mD8JTC+fkz+PP005Ufsr8Y8/"
            "r+gF9eOGpj9+uw4Ky/umP9NBwAU1H5I/bHBH73YCxz8wuogNbGDAP8SSUZP2urk/NkC78zSygj8Yucv3"
            "ruyGP87wTRqXzX8/brqewPqjfD+6aSCEy354P42wtEIOS38/iJywLcINqj+GzIDdJ0RgP8BRiXQG6VA/"
            "4JYyPQJJfT/WrVVe5ptPP5+lWErxkkw/1/eFZmGxVj+aT6+H/NFnP/h5BchfEoA/aS/Iu2JmYT9Str6x"
            "gORQP5aw8MsIuEw/WHg/Y/6zSD/EYzMUSQxDP0EVBNMwbEM/IEAIfHdzQT82ySVR6LeyP2R3anjUo6E/"
            "FPnQmwhE2z/4rb8prg2wPyrYQ+e+kMs/6wr1DyENpD8gT4n0kxaZP6MTd+9r8Zk/aZgRwadRqz/GsBSV"
            "oaOoPxp8IEixdpQ/rDQ8pzFvxD/OqOjBy2PFP9HsvmzgbLw/YMW6g1+HgT8u4QDzkCWBPybWQ16PkHw/"
            "gr4nSAFzfD8ngyIYiKp4P1KxDvlWPn8/onlaR0rnqD/A60UZkORfP7BqW/tqj1A/OOXQvvZ2fD9C4izb"
            "XbFOP6AlTpf7sEs/7B0xVg75VT/CoaOTxdJmP9u9Qp9G7H4/8ugmyuO6YD/mckD0Jj5QP7pY+oAUnUs/"
            "rHKs8r2/Rz9YE9HA6k1CP54xgy1+pkI/ZBiwBa7DQD+SW8m5CuOoP0LIAUSARKA/xtEMInV4uT91GVAW"
            "OhLaPxCLUuNX5rE/qDNbvAwspj8qdAAJTg+nP8a6B6nNRbQ/CNSWMsFosD/w7U4fk5ycPwrb5cgdsMU/"
            "LvuuoB2/0D/+rkN35ZLDP39irf6Ih4Q/YCgO/D9xfD/Ym4hXob9/P03xMYZht4E/+Luke7IKfz/h98Ok"
            "3WWDPxY6a1YyUK0/k3SN/f5aYz8sZxKvDw5UP86w+hnjFYE/pC++Vc1nUj8MD0zMt49QP8stKTeORVo/"
            "wKWncbHvaj8aNrtrqlaCP1ZaNlMq0WM/2LHnx9I9Uz+06bxc4FpQPyy5F1tdH0w/g3aDzhKnRT8mzoeV"
            "owVGPxsz5mXL0EM/4M5JyNktnj/m/SfwCD2iP996EPcYIuY/EbiONljTvT9KBKC2qGayP7FjCyLhLrM/"
            "Jr7fox6Fvz/+tlU9dEW4PwozeZ4vpKU/TMdERzs3zD9aLxfxjoLaP1jhWgna2NQ/o1aNeeU+kz+9S7rB"
            "q4CBPyS3aTcBYIw/ZvWiEK5RkT8aoiiOseqNP1bSK8C+5JE/SP5vrxdxuD98Cl3R1hRxP44+dvBDkWE/"
            "1ul+8Fd7jT8A324TTrtfPwChAi55Ylw/naKkFmqLZj/Aa1ZomYx2P6PqsWnV/Y4/gmEGupqqcD98w5Z6"
            "7i9gP2fKO0lTg1s/Tv9W6xugVz+GcpHKNh9SPwzquj1/T1I/OyhpcMCJUD8P40fApDeJP4C7+4OvRas/"
            "EH/EOVB64D+xB38D2E/UPxdK9cecL9U/s+rgmC734D/YY+9/BpvZP5PeDZlXD8c/ugv5UzDh6z+2OJ0O"
            "+dP8Pw2dfzuGK+8/HE6GWx/jrD+WleYys6qZP+4kATZ0Q6U/wprQV8U+qj/l68MMNzOnPzCR1PWavKw/"
            "wPe1n03M1D/G15eLDhSMP575hEnE8nw/U2P0M6SGqD/8BPvd0Gx6Pwy3vmORtXc/A1Ti8cPWgj86dC6Y"
            "0iCTP/AphyQjI6o/bQs3wl8ojD9nN/YeZFh7P+L/7/WLPXc/gAwodQ33cz8GVDvPIKtuPw7/nFgCD28/"
            "Z9UHT+8DbD+QIGd1EhKgP4oo3UANw8g/JFClG8Dd2j8SbdRCd5/bP7Txc5stOuE/VjhFyuaCzz/mhgCX"
            "6fG2P7ePsrLQsNI/loivd/cn2T+alMPmQxXMP4/la1Wke4o/wIx4Agqgdz9g/VtvUoiDP9uNzacWZIg/"
            "ID/5WS11hj/wwriZ1XuNP2e4hXe1Tbc/KkiOaLvpbT+RKvkfY/peP3WWkfvwnoo/OphTQIa4XD+iefyQ"
            "cONZP4pNigLXkmQ/wAxcNDdYdT9NOdBofO2MP1x0VuoAQG8//ld9INBXXj9XDZCLcspZP+tmnt0CLFY/"
            "AZSMbRURUT/mij4wrVlRP0FpoJpRO08/+qi6xvPXfT/cetEErTWuP8ZCyrbWE9M/8pfd8dqJ2D829TOG"
            "iQ3GP1FLBtOYxq8/Mro9QwIvyT9uVW+gwSvQPyTemVvLIMI/usgGx9YhgT9W0IWyZ5NuP8IqbygERnk/"
            "qbYRdLGdfz9roX3RDEN9P+AeSkUCWIM/Gv9vwSbgrj9qnRZr6bNjP5CDqIVjaFQ/qvt93zuRgT9U+Eej"
            "KPVSPyANNrluGFE/Ymc4hYstWz82Jt+0mENsP79Wf7SLIoM/Usbv6kmsZD8+PzQMqBJUPzSgyKe+D1E/"
            "zjFI7O1VTT/0i6psJ5VGP8orS4Xz9UY/AT6E8fipRD8E0yV6MVlzP/L0C8kkLqQ/3a8YHaKb1z9OU8ka"
            "cGvFPz9C1PE7C68/Qii1kpz6yD+MqnEf3XfQP3Z4PtNLa8I/ENq0LetigT9HbNZOmgZvP1kFwjsIpnk/"
            "GdDwsYcGgD+gHKLBpZN9P3qe1qtYeYM/Qv3m8BHqrj9OcdGx5spjP7FrpCX8f1Q/gbCv5A6hgT89cqw1"
            "fwVTP22N2MMmJlE/BoP3eDFCWz//5byqJU9sP6bUm1P7LIM/TmmR1nO3ZD86/PHCgB1UP57JxO31GFE/"
            "DJAi/7tlTT+QQOxsOaFGP/FTrqUNAkc/cMHRo/O0RD+NrEZCpJtzP7Cb0el1HKQ/1sD3tmAQ8D8cwPu3"
            "RNnVP9rcEy3/N+0/FbqIZs466T/eVZNky5vdP3tUaQOOoZw/C9LAcwWviT9eF5AQFy2VP7ZjkG/W35o/"
            "E4AYOoQYmj/AeodZCFaiP0Ke156Yqs8/kp9NRVBagz/1fX5xnSB0P8c7kWsJi6E/6DmbeQ/0cj/QBwmk"
            "8ShxP+tzuliRSHs/BhlaGg3kjD8BeQ8fYW2jP4LU/eGACYU/KhoGtmZsdD9EbniuZ1xxP0IsgEtL3m0/"
            "csm1gdoIZz/YHkw2jH5nP4sKzOQhG2U/kgOkd7RokD828gPPgg3GP96edaSGD+M/sKkqEEfT8D/skwMI"
            "rTvuP3DpbtCNZd8/fm+Lb6SFnj+cVrLyL1iLP6zrKtVfjJY/BZHsuvbRnD8AR5JsUmKcP7J64IyqSKQ/"
            "JrI/sT/Y0T8g431i0IOFP1Rn1qU5T3Y/gkr8YXiJoz9oOV18TSN1P3SHvIOII3M/S4yxl1SDfj9TUY21"
            "qT2QPyoY9lrxyqU/DiPthgKNhz8PBuzW4912P7fsTkW6b3M/VKK8VPO1cD9CaIH/wrtpP/di+t2RLGo/"
            "6JADFwONZz/iMGvi4pyRP9b90OYDG8k/uBaPgYJG2T++n7Hs6vHePwdIkSgVW8g/quAkrUqehz/xTFyg"
            "fid1P+6ZyU9YcoE/bTS+WmpBhj8yC07Ous2FP6Y0KLJL+I4/ZkyX+ZENuz8OyFCstGBwP6wH1koG/GA/"
            "wu3DB0m1jT+rmrKTPBFgPyWSAUuiFl0/3FSUFRIuZz9Oi66kNaJ4P81lLzbOiZA/F/VRZOHfcT+iarim"
            "71phPzZCyF7ngF0/lPEj8eddWT/O8q8fjIhTP/Z/nWr63lM/ZV8aULrgUT+KfLXC2TV7P+zo1BEP8bI/"
            "4taXkC1GA0Do0wMJD38AQA6PkAcTIsA/zA4JiPzZrD+OjsvA2My3P/tnVWfyrb4/Jsl6umGzvj8kkGx8"
            "LlnGP2Dayo/zC/Q/1Ft6piDQpz/WO4QtdZiYP2iu99wgp8U/u3Upfst3lz/0Y5KF5j6VP2J1S6dr/qA/"
            "XnwViV8xsj/wj6klJ1rIPw/NBdVCP6o/YI9MQDF9mT9baMqJx6mVP6IAoMDHnJI/IiF61v+ZjD8Edr5B"
            "FPyMPzhRL+t5Ioo/KAOe5OO/sj+UtWxibHXsP9KGbZAD2/Q/znMabNoJtD/gtTpGrOahPwJItZLFjq0/"
            "qlFOzbPDsj9QuacmSBGyP+5E9OgBIrk/gDiM09Nm5T+KdgC+qj+aP6RlBklXKYs/GLa+XIqrtz/QYxbg"
            "upmJPw8sAsTVI4c/Ak6eeiBzkj9g7st+R4CjP8AWpQhyPLo/VxHDtw9SnD8zUn5o+3+LP5iIi1WjX4c/"
            "lEo6sQAXhD8dN7fMwuh+P6oT2PGqY38/EiHo0slEfD+e/XyRZwCnP7fqIBoiZN0/ENKn+Ts55j+GVGjU"
            "jYLRP0+hV/8xNeA/Rjuo8tHi4z/wyceeGE3gP19ybtoluuE/iQcDGmHHA0CULn9UG6S/PyzcDEelQrA/"
            "9Ny1QfxL2j9gCeExLSKsPyzTjR+l8Kg/2AF5cvmrsz+Dew1AxYrCP99FeU4KG9o/NFeUOGcNvD/W8vg4"
            "VD+rP6OPTIuvJ6c/+JE+Fufgoz/ua+JcOHmeP/MslGJTwJ4/ZYunAIbLmz8mEAoT88qoPwySOBHRO/A/"
            "nflIq+jkxz+IoYaRT0/WPxqv946b/Mw/mGSlkUmevD+Ko+6sZIGuP6yHs8dYKs0/PmIhRagSij/t/sT6"
            "YdN6PzMBZUbDE6U/3hHVtLVvdj/yP0rE68BzP4GALOW0+H4/EADNG3+/iz/ZGzy6XvSjP3YRThhKboU/"
            "goNdfgvRdD/bNPSCkbBxP7xCxSNpXm4/ONMfDmZEZz+6V8KvAnZnP2OMri4ON2U/gcnu7kVpiD+g0UjK"
            "hW6vP5N0sMx6idA/jgoEDFXFtj+mO3eMjISmP17GQiZ/Hpg/BplrGUw3tz9cckiup4p0P8wADtzCB2U/"
            "LhfOoV2VkD8KnFrgpq5hPz8NHsMGHF8/wFOoC8N5aD9fnNh9LAV2P/B76q58mo8/Woxw+hfrcD9m0Gfk"
            "ym9gP9D8D8qm7ls/ZN3bWvb0Vz/YwhpAEk9SP8D5JnFJYVI/bqyxSKypUD+KSlr/OJCaPz0dQnTf6pk/"
            "v9Rckyw+xT/IVbdth/e0P/i87GyWUaY/TraVAUlOxT9p3eLi7/2CP3IJwCMueHM/XhSkeBuknj/BkCac"
            "O1NwP7tvUvlPuGw/PdVv/I+Rdj+vuSNJ7zyEP/yXqHfFFp0/T+tJDmMrfz8ZHlv40kduP6vUTn7bumk/"
            "RdgO9pgSZj/GKVE5POFgPwskST8H92A/gSOk+Uy9Xj/KfomLeAeIP47HIl5jDac/5BmUPHhwxj/zLm/q"
            "GlK0P3qQlQtuVNI/CmgSEk8ykT/iuIi80seBP2FZPZETlqs/TV2Ol1ZFfT+mVj4LSLt5Pyr0NOFZEIQ/"
            "Ph2BjNyVkT9SvA5pTIqpP+a6NQN8gIs/GrB2y4u1ej8MdJEXDLN2P6AXjop5f3M/BmsfgaDwbT+CwYYT"
            "JU1uP5KD6g2mV2s/PFr3FAMwez8ep2kHbTuuP9/rjce/MsE/jlHjyJYC3T8XrTnBQ7CcP3/MWX4Vu40/"
            "TYtr1CPGtj+dBiYkbxmIP2g+LZMMIoU/9zSgeWhpkD8s5OIXShKcPyinUgFTm7Q/JcQUNNM2lj+bEMty"
            "g5KFP1JZp3GhVYI/GomDSqWBfz9i7z1IFDZ4P2vKql2ming/rwyYvBYgdj/nQYhPHEpxPzO0067Mo64/"
            "Quybj+TW7T8hxwBGPkeuPzzXmleSbp8/ulO9gQ/uxz+SutpyLUmZP19Cwfa+JpY/4XDhnZspoT+7ODF0"
            "TQGtP6IdKMNKaMU/k7oG7FQZpz+jRdDJIW6WPzXDO/F0EJM/T9li1F5ikD8D4o++MDOJPwq3oUTDk4k/"
            "tJACL64Khz+8PDEsTx9wP+V6U0a1krY/3Fcb2GYL0j9fpvlZd6jCP+YzGie8RfE/H8QHe3Xcwj+rT2ct"
            "0kHBP0KF4+8j1ss/3vyhm8Wb3z+awQYM2rD0P4JJpu79TtY/qGX9M+ypxT+bwvlJjmnCP4D06W09pL8/"
            "BjJumH9RuD9IDlUB7Ke4Pz5eyN62ObY/IaQA69AlmD/oLyzcp3vkP/ZTlZi4ZdI/eoLB0lB68D8+SI+v"
            "oEy+P3MGbW8S+rQ/zlfnemOHuD80GK6eXgGiPwkfNasZTMY/4jUt8dsDqD/x5TQ9kVKXP5jruTFE0pM/"
            "U/pSu9oGkT+aqQtBYCaKP6xSmEg/eYo/5L5pv17ihz8E98MmnANQP6avvjCfNpg/vgBmqvAf4T+8FHj9"
            "7ImvPyvjkl3FwKU/ULWa3n+AqT8ymJguGZiSPyu7wl95Drc/pNQ+Hxu5mD9clzMuVASIP9AVh2h6aIQ/"
            "xvWtgrKCgT90OoeEG8x6Pyizhyqs9Xo/Vud69hFpeD/BxfXOtpFAP+gNHumiDok/KLEGuzJm+T8wS9do"
            "89fwP7xGhZKacPI/mCp5R2b5zj8cawBhbHL2Pw5AdTzLItg/nkUqNUBxxz8OsYeRBuzDP3bpBGUSG8E/"
            "LM/QL2w8uj97AzCznH+6P9Z7Gx9f8Lc//NheIrsybD/ne6TB7BW2PwLw3qwTwdg/yqeXNS0cxj+0TeBN"
            "6gSiP9wWff1VZco/mhWDF09srD9XhopJk5qbP/qoxSOxdZc/Tg5zIKkmlD9Kd9sAUfGOP/N/+l3gUI8/"
            "LjRN1gtCjD+nSu2TtGE+P6VQgrV77oc/yIVWNOq1xj9odRrKLdahP8jAEdLNd8o/GEAIhuV7rD/ixHLp"
            "+qmbP6ph496mgpc/26UBnP8wlD85RXNTcv2OP5gW+W+EVo8/uYzSh5JKjD9AtkkuRVE7P0q9qj8dr4U/"
            "MtGAz2eUrj+GF7y9Fd/WP8EfY9XEsLg/Lqsf+5X5pz9jrdI+qWCkP4bD48Xeg6E/1Rw27xbzmj80eULd"
            "BV+bP+TVFYICppg/DYmbbOyuRT9B2diIO1SRP0QkWvUa2OQ/bLVX3fOFxj8khNEtg961P2bL1wyklrI/"
            "mB7T6mH2rz/S6vZynpuoP8rx5z2HBqk/HuefBfCEpj+k8pgA/y9WP80T+FVEl6I/5ga18Iv08T8X73dn"
            "w27hP5hH3LDYot0/xeUmIIN82T/zLSUWd6PTP8QNXPJHANQ/rjFN+aP70T/sF0W6OjtuP4LylQMv3rg/"
            "Dmo51FcO1z+4BIALLGLUP3K7qmkMns8/ersvE3ON0T9JWzrlffnRP+tEDRVKHNA/P3ni6gpRUD8k5oLk"
            "mNWaP9BuOEmE5dQ/8dVrxGU/zz+Sp8aW6yrDP8f/e4Z9j8M/TBEEYhiRwT9ZZwxIBLA/P3uCg2qwDoo/"
            "dwFDcBps0z+vHYfj13HFP+q8ITF258U/WgMjTUupwz/zlk9o0O46P5AZsTGvJYY/1ygLiccNwD+SmosT"
            "Nl7APwQxdeIjar0/nptbPComNz9EaQzstwiDP2VCiFuIlOM/uGtsPEuC4T/AFEC51s4xP8ohE5HaRn0/"
            "CnkbvMb14T+AW0CWohUyP+5vRGGft30/BM1HPmFJMD9VnPERLsV6P7LlqqJHtY0/"
        ),
        "conductance_ratio": 0.2663181792218846,
        "base_mva": 100.0,
        "f_hz": 60.0,
    },
    "case39:published": {
        "gen_bus": _i(
            "HQAAAAAAAAAeAAAAAAAAAB8AAAAAAAAAIAAAAAAAAAAhAAAAAAAAACIAAAAAAAAAIwAAAAAAAAAkAAAA"
            "AAAAACUAAAAAAAAAJgAAAAAAAAA="
        ),
        "bus_number": _i(
            "HgAAAAAAAAAfAAAAAAAAACAAAAAAAAAAIQAAAAAAAAAiAAAAAAAAACMAAAAAAAAAJAAAAAAAAAAlAAAA"
            "AAAAACYAAAAAAAAAJwAAAAAAAAA="
        ),
        "rating_mva": _f(
            "AAAAAABAkEAAAAAAADCEQAAAAAAAqIZAAAAAAABghEAAAAAAAMB/QAAAAAAAeIVAAAAAAAAggkAAAAAA"
            "AKCBQAAAAAAACItAAAAAAAAwkUA="
        ),
        "emf": _f(
            "3QF0fC6a8T/iSWP3hMnzPyyVauGWaPI/9Vi7VaVJ8T9l2BHG/Fj2P7ePszpSDfM/APCdk7w68j+pswNw"
            "3hzxP9ZVXS0JLvI/6s+8glCU8D8="
        ),
        "theta_star": _f(
            "ywa6xcl7r79G1kwyCJPZP5Vcn8BbndM/1bIUze9V0D9JKIK6Ts3dP2P0ufja0tI/nPryojec0z9TlHJ1"
            "dWbQP+6OTtUkFN8/i8IKE8RFyb8="
        ),
        "machine_power": _f(
            "AAAAAAAABEDJsb57Zh0bQAAAAAAAABpASOF6FK5HGUBSuB6F61EUQAAAAAAAABpAZmZmZmZmFkCamZmZ"
            "mZkVQJqZmZmZmSBAAAAAAAAAJEA="
        ),
        "coupling_upper": _f(
            "2Pjbk0OZ8D+MNyRil/zzP1j79eolYvI/VIfn7iNg3z/gvpMbzKDyP7gM54ivUu4/OFP5/BlICUAGk5B2"
            "eF/7P7U+TQGjFBRAsgpyikSrAUAsL/AiMfTlP3jB7iXwntI/SLqXpt1B5j829B+RJR3iP075yPJnzeE/"
            "pJt4he7D3D+27mhE1i4IQKpUU1F5tu0/SAca+/9U2T+c73zyVBzuP1THPKXDgeg/YpbStcud5T/dKvNG"
            "hzbiPyLLyhJ1PQhAkdUxVVodBUDy5QBngjv+Pyivwt/vm/g/JA6eMv3A5T+otsduMb3oP/55QExamvY/"
            "tlZZT5sL6j+ytAdOuTLlP4rNaWVUitI/AvGwazHj1D+s5BpqkijjP4YuzqOlNRBA7u2U8bcL5j9Qj6xK"
            "HxfpP+ZnCoOl6vY/i4ThNl7x4T8N925FFGvkP9YokSN3pvI/2CR5EVss9T8UUiWhYg0EQJkh0aqKGfg/"
        ),
        "conductance_ratio": 0.7316217717728565,
        "base_mva": 100.0,
        "f_hz": 60.0,
    },
}


def reduced(case: str) -> dict:
    """The reduced network of ``case`` (the keys of ``power_grid.reduce_network``)."""
    data = dict(_DATA[case])
    n = data["gen_bus"].shape[0]
    coupling = np.zeros((n, n))
    coupling[np.triu_indices(n, 1)] = data.pop("coupling_upper")
    data["coupling"] = coupling + coupling.T
    return {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in data.items()}
