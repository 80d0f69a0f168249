"""Place names, route numbers and panel texts drawn on synthetic boards (kanji, romaji)."""

from __future__ import annotations

#: (kanji, romaji) destinations as they appear on Kanto guide signs.
PLACES: tuple[tuple[str, str], ...] = (
    ("新宿", "Shinjuku"), ("渋谷", "Shibuya"), ("池袋", "Ikebukuro"), ("品川", "Shinagawa"),
    ("上野", "Ueno"), ("銀座", "Ginza"), ("横浜", "Yokohama"), ("川崎", "Kawasaki"),
    ("千葉", "Chiba"), ("大宮", "Omiya"), ("八王子", "Hachioji"), ("立川", "Tachikawa"),
    ("府中", "Fuchu"), ("三鷹", "Mitaka"), ("町田", "Machida"), ("浦和", "Urawa"),
    ("所沢", "Tokorozawa"), ("船橋", "Funabashi"), ("柏", "Kashiwa"), ("成田", "Narita"),
    ("羽田空港", "Haneda Airport"), ("東京駅", "Tokyo Sta."), ("日本橋", "Nihombashi"),
    ("霞が関", "Kasumigaseki"), ("六本木", "Roppongi"), ("赤坂", "Akasaka"), ("青山", "Aoyama"),
    ("目黒", "Meguro"), ("世田谷", "Setagaya"), ("練馬", "Nerima"), ("板橋", "Itabashi"),
    ("王子", "Oji"), ("赤羽", "Akabane"), ("足立", "Adachi"), ("葛飾", "Katsushika"),
    ("江戸川", "Edogawa"), ("錦糸町", "Kinshicho"), ("両国", "Ryogoku"), ("浅草", "Asakusa"),
    ("秋葉原", "Akihabara"), ("神田", "Kanda"), ("大手町", "Otemachi"), ("有明", "Ariake"),
    ("台場", "Daiba"), ("蒲田", "Kamata"), ("調布", "Chofu"), ("吉祥寺", "Kichijoji"),
    ("荻窪", "Ogikubo"), ("中野", "Nakano"), ("高円寺", "Koenji"), ("五反田", "Gotanda"),
    ("大崎", "Osaki"), ("恵比寿", "Ebisu"), ("原宿", "Harajuku"), ("四谷", "Yotsuya"),
    ("市ケ谷", "Ichigaya"), ("飯田橋", "Iidabashi"), ("水道橋", "Suidobashi"), ("本郷", "Hongo"),
    ("巣鴨", "Sugamo"), ("西新井", "Nishiarai"), ("草加", "Soka"), ("越谷", "Koshigaya"),
    ("松戸", "Matsudo"), ("市川", "Ichikawa"), ("浦安", "Urayasu"), ("厚木", "Atsugi"),
    ("相模原", "Sagamihara"), ("藤沢", "Fujisawa"), ("鎌倉", "Kamakura"), ("青梅", "Ome"),
    ("所沢インター", "Tokorozawa IC"), ("都心", "Toshin"), ("環八通り", "Kanpachi-dori"),
)

#: Expressway names (kanji, romaji) for green boards.
EXPRESSWAYS: tuple[tuple[str, str], ...] = (
    ("東名高速", "Tomei Expwy"), ("中央道", "Chuo Expwy"), ("関越道", "Kan-etsu Expwy"),
    ("東北道", "Tohoku Expwy"), ("常磐道", "Joban Expwy"), ("圏央道", "Ken-O Expwy"),
    ("外環道", "Gaikan Expwy"), ("湾岸線", "Wangan Route"), ("首都高", "Shuto Expwy"),
)

#: Prefecture names printed at the bottom of a prefectural-route hexagon (kanji, type word).
PREFECTURES: tuple[tuple[str, str], ...] = (
    ("東京都", "都道"), ("埼玉県", "県道"), ("神奈川県", "県道"), ("千葉県", "県道"),
    ("大阪府", "府道"), ("北海道", "道道"), ("茨城県", "県道"),
)

#: Texts of expressway sub-panels: (kanji line, latin line).
PANEL_TEXTS: tuple[tuple[str, str], ...] = (
    ("出口", "EXIT"), ("入口", "Entrance"), ("料金所", "Toll Gate"), ("非常駐車帯", "Emergency"),
    ("出口", "EXIT 1km"), ("出口", "EXIT 2km"), ("出口", "EXIT 500m"),
)
